"""One sample-by-sample loop for simulation and the real rig, made of parts.

Each sample: read, estimate, check, control, check, write, log (:func:`run_loop`). The
parts: an I/O backend (a simulated plant or hardware), an estimator, a controller,
the interlocks, a clock (virtual or wall) and a logger.
"""
