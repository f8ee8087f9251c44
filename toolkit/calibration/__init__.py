"""Bond coefficients: per-phase (Kr, Ks, Kb) values and their file (``coefficients``), the measured
single-phase response curve of a packing (``response``) and the calibration on a given packing
that maps target moduli (k, mu) to coefficients (``fit``)."""
