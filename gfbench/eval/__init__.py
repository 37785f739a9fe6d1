"""Judging runs: error tracks against truth, the score, the regression baseline and
suite, Monte Carlo ensembles and their posterior Cramer-Rao bound, and the review report
with its plots.
See docs/scoring.md.
"""
