"""The structure bands of SPEC 3.8 (docs/schedules.md): what a packing may lose against its random walk.

:func:`engine.report.structure` tests all of them on a finished run; the runner's ``structure_lost`` (auto's
``restart`` round) tests the two bending ones while it runs.
"""

BAND_KAPPA2 = 0.6  # kappa2-hat at least this fraction of the walk's
BAND_KAPPA1 = 0.25  # kappa1-hat at least this fraction of the walk's
BAND_BETA = 0.3  # beta-hat within this relative distance of the walk's (requested beta <= 1)
BAND_BETA_PLANAR = 0.5  # beta-hat at least this fraction of the walk's (requested beta > 1)
BAND_VOLUME_FRACTION = 0.01  # the measured volume fraction within this of the request
