"""Pure ndarray kernels: no I/O, no printing, no global state."""
