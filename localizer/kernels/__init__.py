"""The hot loops, JIT-compiled with Numba; the only place where they live.

One module per stage, with the helpers they share in `common`:

- `common`: bilinear sampling of the distance field, the losses ρ, the argument tuples;
- `cost`: J(q) at poses and over grids of poses (method.md eq 10);
- `pyramid`: quantizing and min-pooling the field for the branch and bound;
- `bnb`: heading tables, bounds, dives and the depth-first branch and bound;
- `ray`: ray casting through an occupancy grid;
- `refine`: the local grid descent that refines each hypothesis;
- `threads`: the thread layer the parallel kernels run on (`share`, `split`), instead of
  Numba's ``prange``.

Every function is private (``_``-prefixed), takes only contiguous arrays, scalars and
the `typing.NamedTuple` bundles of `common` and `bnb` (Numba passes a NamedTuple as one
argument, which replaces long positional lists), and raises nothing: the modules around
them validate, convert and assemble results. Importing compiles nothing; each kernel
compiles, or loads from Numba's on-disk cache, on first call.

Numba's cache tracks the file of each kernel, not the files of the helpers it inlines:
after editing `common`, delete the ``__pycache__/*.nbi`` and ``*.nbc`` files of this
package (a fresh install starts with none).
"""

from .common import GAUSSIAN, MIXTURE, TRUNCATED, FieldView, LossView, PointsView

__all__ = ["GAUSSIAN", "MIXTURE", "TRUNCATED", "FieldView", "LossView", "PointsView"]
