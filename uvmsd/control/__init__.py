"""Controllers of the paper (Eqs. 46-66) and the baselines; pure array code, no I/O."""
