"""Traces -> numbers, figures and pages. Runs nothing: everything here reads a trace.

    series.py     a trace as arrays
    metrics.py    metrics.json from a trace
    claims.py     the paper's claims, computed from metrics
    plots.py      matplotlib figures
    snapshots.py  top-down pictures rendered headless with PyBullet
    pages.py      report.md pages and the printed summary
"""
