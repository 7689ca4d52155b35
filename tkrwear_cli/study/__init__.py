"""Design studies: case expansion and names, compare table, response surface, refinement (pure), and
the Dask executor (scheduling only); the run-directory work is in stages/sweep.py and stages/compare.py."""
