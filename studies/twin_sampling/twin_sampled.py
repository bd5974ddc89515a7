"""The point-sampled twin tried for the equation and forward fits (switch_tried.diff), for the scripts."""
from compare.fit.twin import twin_file as _twin_file


def twin_file(path, case, model, noise=0.0, seed=0, sol=None):
    """`compare.fit.twin.twin_file` with the phases sampled as a DEM run's are (`dem_like=True`)."""
    return _twin_file(path, case, model, noise, seed, sol=sol, dem_like=True)
