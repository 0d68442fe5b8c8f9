"""Demonstration data sets (optional ``data`` extra).

``load_lasa`` gives the LASA handwriting motions in metres and seconds: per motion a list of
``LasaDemo`` with positions [T, 2], velocities [T, 2], accelerations [T, 2], times [T] and dt.
"""

from jaxasm.data.lasa import MM_PER_M, MULTI_PATTERN_SHAPES, LasaDemo, lasa_shapes, load_lasa

__all__ = ["MM_PER_M", "MULTI_PATTERN_SHAPES", "LasaDemo", "lasa_shapes", "load_lasa"]
