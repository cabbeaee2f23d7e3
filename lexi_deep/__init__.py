"""lexi_deep: LexiSafe and its baselines in PyTorch."""
