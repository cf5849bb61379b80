"""Estimators (EKF, UKF, CKF, square-root and adaptive CKF, information fusion, sliding-mode observer).

Not implemented yet: this package is reserved for the estimators issue (paper A eq. 3-23, paper B
section 2.3). Nothing here is usable today.
"""
