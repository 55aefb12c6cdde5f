"""Numba kernels: flat arrays in, flat arrays out; no pycolmap."""
