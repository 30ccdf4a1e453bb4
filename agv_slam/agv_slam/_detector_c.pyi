"""Types of the compiled hot path (_detector_c.c); agv_slam.detector calls it."""

import numpy as np
import numpy.typing as npt

_F = npt.NDArray[np.float64]
_I = npt.NDArray[np.intp]
_B = npt.NDArray[np.bool_]

def spike(r: _F, lo: float, far_above: float, far_range: float, report_max: float,
          one_side: float, both_sides: float, merge_gap: float, max_skipped: int,
          angle_min: float, inc: float, rod_d_hi: float, rod_d_lo: float, radius: float
          ) -> tuple[_F, _F, _F, _I, _F, _F, _I, _I, _F, _B]: ...
def cluster(r: _F, lo: float, far_above: float, far_range: float, report_max: float,
            ratio: float, gap_m: float, max_skipped: int, line_tol: float, angle_min: float,
            inc: float, rod_d_hi: float, rod_d_lo: float, radius: float
            ) -> tuple[_F, _F, _F, _I, _F, _F, _I, _I, _F, _I]: ...
def fit_circles(x: _F, y: _F, counts: _I) -> tuple[_F, _F, _F, _B] | None: ...
def rod_diameters(x: _F, y: _F, counts: _I, r_mean: _F, d_lo: _F, d_hi: _F,
                  middle_extent: _F, fit_var_scale: float) -> tuple[_F, _F] | None: ...

