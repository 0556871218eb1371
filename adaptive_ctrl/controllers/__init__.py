"""The controllers: the paper's observer-based backstepping designs and the baselines."""
