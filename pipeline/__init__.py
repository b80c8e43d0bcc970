"""The pick pipeline: frame -> proposals -> grounding -> grasp candidates -> pick plan -> execution.

One implementation that the console's session, the benchmarks and the ROS 2 bridge all call, over
any :class:`core.cell.WorkCell`. It is the one place that decides the viewpoint the grasp planner
orients normals by, how the cell's fixtures are masked out of the clouds, and which named regions
queries can use.
"""

from pipeline.pick import (
    MAX_QUERIES_AT_ONCE,
    QUERY_SEPARATOR,
    GraspSet,
    GraspTarget,
    PickPipeline,
    merge_results,
    split_queries,
)
from pipeline.sensed import ComposedCell, SensedConfig, execute_sensed

__all__ = [
    "MAX_QUERIES_AT_ONCE",
    "QUERY_SEPARATOR",
    "ComposedCell",
    "GraspSet",
    "GraspTarget",
    "PickPipeline",
    "SensedConfig",
    "execute_sensed",
    "merge_results",
    "split_queries",
]
