"""Hypothesis profiles for every test folder (STYLE.md item 9).

The profiles (``ci``, the default: derandomized, no example database, no deadline, print the
reproduction blob; ``thorough``: many more examples, randomized) are defined once, in
``proofs_check.settings``, and chosen by ``LEXISAFE_PROFILE`` (``LEXISAFE_PROFILE=thorough``);
its docstring says what each profile sets.
"""

from proofs_check.settings import load_hypothesis_profile

PROFILE = load_hypothesis_profile()
