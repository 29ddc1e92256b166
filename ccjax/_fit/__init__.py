"""Layer 6: fitting control cages to scans with optimistix.

`fit.fit_cage` is the driver; `problem.FitProblem` holds the data of one fit; each method is a Module in its
own file (`lifted.Lifted`, `closest_point.ClosestPoint`, both `method.AbstractFitMethod`s). The solver pieces:
`levenberg_marquardt` (the solver), `descent` (damped step), `trust_region` (carried step size), and the linear
solvers `linear` (interface, `Truncated`), `cgls`, `schur`. Host-side pieces: `cages` (starting cages),
`cage_from_scan` (quad cages built from scans), `correspondence` (the fixed sample sites of the refined
surface: KD-tree starts and coverage sites; every foot point is `ccjax.project`'s, via `problem.FitProblem`),
`regularizers`, `residuals`, `results`, `metrics`, `progress`.
"""
