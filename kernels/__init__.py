"""Numba kernels of jamrheo: flat arrays in, arrays out, no I/O, no globals.

Every kernel is ``@njit(cache=True)``; a kernel's helpers live in the same
module, because Numba's cache does not notice edits in other files.
The validating, allocating wrappers live in :mod:`pipeline`.
"""
