"""kobot-experiments: the paper's simulation experiments, figures and comparison report."""
