"""Controllers (feedback linearization + sliding mode + fuzzy gain, multistep predictive control, UAV guidance).

Not implemented yet: this package is reserved for the controllers issue (paper B eq. 2-9, paper A
eq. 24-28). Nothing here is usable today.
"""
