"""What :func:`plant_emulator.kernel.advance` takes: the ``scalars`` array's layout and the
argument types it is compiled for (numba's signature syntax), without importing numba."""

from __future__ import annotations

#: Indices into the ``scalars`` array of :func:`plant_emulator.kernel.advance`.
DT, H_TOP, H_BHA, ZETA_TOP, I_TD, DAMPING, OMEGA_C = range(7)

#: ``advance``'s types: C-contiguous float64/bool/int64 arrays, the step count, three
#: floats, the scalars, the junctions, three arrays per cell, three flags.
SIGNATURE = (
    "Tuple((f8, f8, f8, b1))("
    "f8[::1], f8[::1], f8[::1], b1[::1], i8, f8, f8, f8, f8[::1], "
    "i8[:, ::1], f8[:, ::1], f8[::1], f8[::1], f8[::1], b1, b1, b1)"
)
