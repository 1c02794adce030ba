"""numba tools shared by the compiled cores and the compiled drivers.

``cache``: ``njit_nonrt``, ``rebind`` and the guard that keeps numba's on-disk cache in step
with the code a kernel inlines; ``hints``: LLVM intrinsics (prefetch, fused multiply-add);
``vmath``: branch-free sin / cos that vectorise. Imports nothing else of jointlab.
"""
