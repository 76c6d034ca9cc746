"""The names a user picks from on the command line, in a module that imports nothing.

`localizer.cli` builds its parser from these before it loads NumPy or Numba, so that
``globloc --help`` and a bad flag answer at once; the modules that act on a choice
import their names from here.
"""

LOSSES = ("truncated", "gaussian", "mixture")
"""Observation-model losses (`localizer.model.ModelConfig.loss`); the first is the default."""

METHODS = ("bnb", "grid")
"""Search methods (`localizer.search.SearchConfig.method`); the first is the default."""

CALIBRATIONS = ("cells", "neff", "none")
"""Covariance calibrations (`localizer.covariance.CovarianceConfig.calibration`)."""
