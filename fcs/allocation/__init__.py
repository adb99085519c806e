"""Control allocation: the one active-set WLS solver and the CA1 / CA2 / CA3 / pinv transformations."""
