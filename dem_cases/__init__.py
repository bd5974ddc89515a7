"""dem_cases stage of granconv: a case → LIGGGHTS → particles.h5 (`run_dem`, `DemStage`)."""
from dem_cases.stage import DemStage, run_dem

__all__ = ["DemStage", "run_dem"]
