"""The paper's experiments: Table I (models), Fig. 4 (learning curves), Table II (robustness), Fig. 5 (LPPR)."""
