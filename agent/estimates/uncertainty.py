"""Per-cycle bucket-load uncertainty: one standard deviation, in tonnes.

Three independent parts, added in quadrature, then widened for an approximate match:

- the model's error: what the load model gets wrong on a bucket whose pressure it reads
  right. A field calibration measured it: its leave-one-out RMSE (``[load_model.fitted]
  loo_rmse_t``, an honest prediction error of 10-12 weighed buckets; ``rmse_t`` where an
  older calibration wrote no leave-one-out figure). Without a calibration (a static map
  or a maker's a and b) the documented error of an uncalibrated model, UNCALIBRATED of
  max_load (measured 8.6-9.6% RMSE on load-sensing and line-loss hydraulics; docs/calibration.md
  "Field calibration");
- the window's own noise: p_theta is the median of the pressure samples used (I1 and
  I2 of equations 9-10); its standard error is 1.2533 x their spread / sqrt(n_eff), with
  n_eff the independent readings among them (CORRELATION s apart: the pump's response
  and the lift-rate filter tie neighbouring samples), scaled by a t/bar. A cycle whose
  lift was jerky, or cut short, gets a wider band; a steady one adds nearly nothing
  (the calibration's residuals already hold its typical noise);
- an approximate match (an edited event word) may have the wrong [t_b, t_u]: each edit
  multiplies the whole by EDIT_INFLATION.

The band this gives is random error only: a drift of the whole model (a calibration at
another oil temperature, worn hydraulics) moves every cycle the same way and is what the
weighbridge reconciliation measures.
"""

from __future__ import annotations

import math

from shared.profile import LoadModel

__all__ = ["load_sd", "model_sd", "UNCALIBRATED", "CORRELATION", "EDIT_INFLATION",
           "MEDIAN_SE", "Z90"]

#: 1-sigma error of an uncalibrated load model, share of max_load
UNCALIBRATED = 0.10
#: s between independent pressure readings within a lift
CORRELATION = 0.2
#: factor per edit of an approximate match
EDIT_INFLATION = 2.0
#: standard error of a median over that of a mean, normal samples (sqrt(pi / 2))
MEDIAN_SE = math.sqrt(math.pi / 2)
#: a two-sided 90% band is +-Z90 standard deviations
Z90 = 1.6449


def model_sd(model: LoadModel, max_load: float) -> float:
    """The load model's own 1-sigma error, t (see the module's docstring)."""
    fitted = dict(model.fitted)
    for key in ("loo_rmse_t", "rmse_t"):
        v = fitted.get(key)
        if isinstance(v, int | float) and math.isfinite(v) and v >= 0:
            return float(v)
    return UNCALIBRATED * max_load


def load_sd(model: LoadModel, max_load: float, spread: float, samples: int, rate: float,
            edits: int = 0, robust: bool = True) -> float:
    """1-sigma uncertainty (t) of one cycle's load estimate: ``spread`` (bar) and
    ``samples`` of the pressure readings used, at ``rate`` Hz; ``edits`` of its match;
    ``robust`` when p_theta is their median (else their mean, eq. 11)."""
    n_eff = max(1.0, samples / max(rate * CORRELATION, 1.0))
    se_p = (MEDIAN_SE if robust else 1.0) * max(spread, 0.0) / math.sqrt(n_eff)
    var = model_sd(model, max_load) ** 2 + (model.a * se_p) ** 2
    return math.sqrt(var) * EDIT_INFLATION ** max(edits, 0)
