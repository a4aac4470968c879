"""Phase ReLock: 3D localisation of RFID tags from phase reads along a curved aperture.

Pure numpy/scipy (pyarrow for Parquet, imported on use). Method after "Trajectory Planning
of a Moving Robot Empowers 3D Localization of RFID Tags with a Single Antenna".

    from relock import locate
    from relock.io import read_read_table, write_estimates
    est = locate(read_read_table("reads.csv"), fuse="joint", ci_threshold_m=1.0)
"""

from relock.core import LocateConfig, LocateError, locate
from relock.io import EstimateTable, ReadTable, ReadTableError

__all__ = ["EstimateTable", "LocateConfig", "LocateError", "ReadTable", "ReadTableError",
           "locate"]
