"""Class-agnostic object proposals from one RGB-D frame (geometry only, no naming).

:func:`propose_objects` (:mod:`.propose`) runs the steps; each module holds one job:

- :mod:`.config`: :class:`ProposalConfig`, the knobs of every step.
- :mod:`.points`: back-projection of the valid depth pixels through per-pixel rays (:class:`RayCache`).
- :mod:`.fixtures`: the workspace bounds and the fixture boxes masked out of the cloud.
- :mod:`.plane`: the table plane (seeded RANSAC, least-squares refit).
- :mod:`.noise`: the depth noise measured on the table, flying pixels, dropouts, depth smoothing.
- :mod:`.noise_clusters`: clusters and pixels that are bumps of the noise, removed.
- :mod:`.clusters`: voxel DBSCAN, point labels, growing into the margin band.
- :mod:`.merge` / :mod:`.split`: fragments merged, touching objects split.
- :mod:`.build`: masks, 2D boxes, clouds and oriented 3D boxes of the proposals.
- :mod:`.result`: :class:`ProposalSet`, what a call returns.
"""

from perception.proposals.config import Box, ProposalConfig
from perception.proposals.noise import flying_pixels, has_dropouts, table_noise_sigma
from perception.proposals.plane import Plane, find_table_plane
from perception.proposals.points import RayCache, pixel_rays, valid_points
from perception.proposals.propose import propose_objects
from perception.proposals.result import ProposalSet
from perception.proposals.split import concave_creases

__all__ = [
    "Box",
    "Plane",
    "ProposalConfig",
    "ProposalSet",
    "RayCache",
    "concave_creases",
    "find_table_plane",
    "flying_pixels",
    "has_dropouts",
    "pixel_rays",
    "propose_objects",
    "table_noise_sigma",
    "valid_points",
]
