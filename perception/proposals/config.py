"""The settings of :func:`~perception.proposals.propose_objects`, one flat frozen dataclass.

The fields are grouped by the step that reads them, in the order the steps run: the table plane, the
height test, clustering, growing into the margin band, splitting and merging clusters, the workspace and
fixtures, the display cloud, and the noise-aware steps that only noisy frames take. Lengths are in metres
unless a field says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

Box = tuple[tuple[float, float, float], tuple[float, float, float]]
"""A world-frame axis-aligned box as its (lo, hi) corners."""


@dataclass(frozen=True)
class ProposalConfig:
    """Knobs of :func:`~perception.proposals.propose_objects` (metres unless stated)."""

    # --- Table plane (perception.proposals.plane) ---------------------------------------------------
    voxel_size: float = 0.005
    """Voxel edge of the downsampled cloud that DBSCAN clusters. With it ``dbscan_eps``,
    ``assign_max_distance`` and ``min_object_points`` are for a cloud sampled finer than a voxel; a coarser
    one (a camera whose pixels cover more than a voxel) scales them (``perception.proposals.scale``)."""
    plane_distance_threshold: float = 0.006
    """RANSAC inlier distance for the table plane; also how far below the table a band pixel may lie."""
    plane_ransac_iterations: int = 300
    """RANSAC iterations per extracted plane."""
    plane_max_tilt_deg: float = 20.0
    """A plane counts as the table only if its normal is within this angle of world +Z."""
    max_plane_attempts: int = 3
    """Planes extracted (largest first) when looking for the table."""
    plane_sample_points: int = 10_000
    """RANSAC runs on a random subsample of this many valid points."""
    table_min_fraction: float = 0.1
    """A horizontal plane must hold this fraction of the valid points to count as the table."""

    # --- Height above the table ---------------------------------------------------------------------
    above_plane_margin: float = 0.005
    """Points must be at least this far above the table to belong to an object."""
    max_object_height: float = 0.5
    """Points higher than this above the table are ignored (robot arm, camera rig)."""

    # --- Clustering (perception.proposals.clusters) ---------------------------------------------------
    dbscan_eps: float = 0.012
    """DBSCAN neighbourhood radius on the voxel centroids."""
    dbscan_min_points: int = 8
    """DBSCAN core-point neighbour count; fewer voxels than this make no cluster at all."""
    min_object_points: int = 15
    """Minimum voxel points in a cluster."""
    min_object_area: float = 1.6e-4
    """Minimum surface a mask covers (m^2; each pixel counts its footprint at its depth, see
    :mod:`perception.proposals.scale`), so the same objects pass at any resolution, lens or distance. 1.6 cm^2
    is the 40 pixels this used to be, at the default camera's 0.92 m."""
    min_object_pixels: int = 12
    """Floor under ``min_object_area``: a mask of fewer pixels is no object at any resolution (too few to
    crop, name or box)."""
    max_object_extent: float = 0.6
    """Clusters wider than this (largest horizontal side) are not objects (walls, the table edge)."""
    assign_max_distance: float = 0.012
    """Full-resolution pixel -> nearest clustered voxel: farther than this stays unassigned."""
    sampled_slope_deg: float = 60.0
    """The steepest surface (degrees from facing the camera) whose points DBSCAN's neighbourhood must
    still find dense: along such a surface the pixels step 1 / cos of it farther apart than the pixel
    spacing (the sides of an object seen from above). Once that step exceeds ``voxel_size`` the voxels
    there are no longer all filled and ``dbscan_eps`` grows with the step
    (:func:`~perception.proposals.scale.for_sampling`); otherwise a small object's voxels part at its
    steepest band and it becomes two proposals (a duck from above, head and body)."""

    # --- Growing into the margin band (perception.proposals.clusters) --------------------------------
    grow_xy_radius: float = 0.002
    """Pixels in the margin band just above the table join an object when their horizontal position
    lies under that object's higher points (within this radius): recovers the bottom of the object's
    sides that the margin cut off, without taking the table around it. 0 disables."""
    grow_max_dz: float = 0.01
    """Only object points lower than margin + this vouch for band pixels under them."""
    grow_min_height: float = 0.001
    """Band pixels must stand at least this far above the table to join an object: the bottom of a wall
    rises from the table, while the table around an object's base lies on it. Without this floor a ring
    of table as wide as ``grow_xy_radius`` joins every object a camera sees from above (a sharp camera
    straight down sees a rim round a duck), and the crops show it."""

    # --- Splitting touching objects (perception.proposals.split) -------------------------------------
    split_touching: bool = True
    """Split clusters of touching objects along depth discontinuities and chromaticity edges."""
    split_depth_jump: float = 0.008
    """Neighbouring pixels whose camera depth differs by more than this (+1% of the depth) are an edge."""
    split_chroma_jump: float = 0.07
    """Neighbouring pixels whose chromaticity (r, g of r+g+b normalised) differs more are an edge;
    brightness (shading) is ignored, so the faces of one flat-coloured object do not split it. Also the
    largest chromaticity difference at which two parts or fragments count as one colour."""
    split_concave_deg: float = 0.0
    """Normals that turn towards each other by more than this (degrees) mark a concave crease, where two
    objects meet without a depth jump (boxes pushed together; noise-free frames only). 0, the default,
    disables it: at angles that separate boxes, curved objects (ducks, teddies, mugs) crease too and
    fragment. Meant to be used with ``split_same_colour``."""
    split_same_colour: bool = False
    """Keep parts of one colour apart (two touching red cubes, one behind the other) unless a part stands
    over the others' footprint (``same_colour_overlap``): then they are one object seen with a depth jump
    inside it (a mug's inside past its rim). Off by default because a mug's handle and a duck's head lie
    beside their bodies' footprints and would become fragments. Objects stacked on a larger one of the
    same colour stay one proposal either way."""
    same_colour_overlap: float = 0.5
    """The fraction of a same-coloured part's points (xy) inside the convex hull of the others' at or
    above which it belongs to them (when splitting, and when merging clusters of similar size)."""
    split_min_fraction: float = 0.08
    """A part must hold this fraction of its cluster's pixels (and cover ``min_object_area``) to stand alone."""

    # --- Merging fragments (perception.proposals.clusters) --------------------------------------------
    merge_fragments: bool = True
    """Merge a small cluster into a bigger one of the same colour nearby (a mug's handle seen apart
    from its body). Safe because separate objects stand farther apart than ``merge_distance`` (the
    sim's spread scenes keep them at least 2 cm apart)."""
    merge_distance: float = 0.015
    """A fragment merges only when one of its points lies this close to a point of the bigger cluster; for
    a part over the other's footprint, this close on the table and in height apart
    (``perception.proposals.merge``)."""
    merge_max_fraction: float = 0.35
    """Only clusters with fewer pixels than this fraction of the bigger one are merged into it, unless one
    stands over the other's footprint (``same_colour_overlap``)."""
    merge_sliver_fraction: float = 0.1
    merge_sliver_distance: float = 0.025
    """A sliver, a cluster with fewer pixels than ``merge_sliver_fraction`` of a bigger one of its colour,
    joins it from this far: a mug's handle seen past its body, whose hidden roots leave a gap wider than
    ``merge_distance`` between what the camera sees of the two. Still closer than separate objects stand
    in the sim's spread scenes."""

    # --- Workspace and fixtures (perception.proposals.fixtures) ---------------------------------------
    workspace_min: tuple[float, float, float] | None = None
    """Optional world-frame lower corner of the workspace; points below it on any axis are ignored."""
    workspace_max: tuple[float, float, float] | None = None
    """Optional world-frame upper corner of the workspace; points above it on any axis are ignored."""
    exclude_boxes: tuple[Box, ...] = ()
    """Known fixtures as world-frame axis-aligned boxes (lo, hi): the robot's links at its current
    joint state, the tray's floor and walls. Points inside are masked out before clustering, the way
    a real cell filters its own robot from the camera cloud using the URDF and joint states."""

    # --- Display cloud (perception.proposals.result) --------------------------------------------------
    max_scene_points: int = 60_000
    """Cap of the display scene cloud (uniform subsample)."""

    # --- Noisy depth (perception.proposals.noise, noise_clusters) -------------------------------------
    # The windows and counts in pixels here (core_window, core_min_pixels, object_smoothing, and the 3x3
    # flying-pixel and 5x5 hole-closing neighbourhoods in the code) stay in pixels on purpose: they average
    # or test the depth noise, and that lives in pixels, not in the scene (dex's field is drawn on every 4th
    # pixel whatever the resolution; a real sensor's comes from its matching window). The thresholds they
    # are compared with are measured through the same windows on the frame's own table.
    noise_adaptive: bool = True
    """Measure the depth noise on the table (robust spread of the table points' heights) and, when it
    exceeds ``noise_floor``, switch the noise-aware steps on (see ``propose_objects``); frames with
    dropouts among their valid pixels also lose their flying pixels. A noise-free frame takes exactly
    the noise-free path."""
    noise_floor: float = 0.001
    """Table height spread (m, 1.4826 x MAD, in depth units) above which a frame counts as noisy."""
    noise_margin_sigmas: float = 2.0
    """Noisy frames: points must stand this many noise sigmas above the table (at least
    ``above_plane_margin``) to belong to an object."""
    core_window: int = 9
    """Noisy frames: side (pixels) of the window over which heights are averaged for the core test."""
    core_sigmas: float = 5.0
    """Noisy frames: a cluster is an object only if it holds ``core_min_pixels`` pixels whose
    window-averaged height clears this many sigmas of the averaged table noise (and the margin):
    bumps of the noise field are small and only a few pixels wide, objects are neither."""
    core_min_pixels: int = 12
    """Noisy frames: how many core pixels (see ``core_sigmas``) make a cluster an object."""
    core_contrast: float = 12.0
    """Noisy frames: median RGB distance (0-255) from a thin cluster's pixels to the nearest colour of
    the table around it above which it is an object, not a bump of the noise (see ``core_sigmas``)."""
    flying_jump: float = 0.01
    """Frames with dropouts: a pixel whose depth differs from the median of its 3x3 neighbourhood by
    more than this (or 4 noise sigmas) is a flying pixel (a mixed return at an edge) and is dropped."""
    object_smoothing: int = 7
    """Noisy frames: window (pixels) over which an object's depth is averaged (its own pixels only)
    before its cloud and 3D box are computed; 0 or 1 disables."""
    box_trim: float = 0.005
    """Noisy frames: the fraction of an object's points ignored at each end of each horizontal 3D box
    axis, so a few stray points do not stretch the box (more would cut a mug's handle off its box)."""
    box_trim_top: float = 0.02
    """Noisy frames: the fraction of an object's points ignored at its top."""
    fill_holes: bool = True
    """Frames with dropouts: pixels with no depth (dropouts, projector shadow) enclosed by an object's
    mask (a 5x5 closing) join it, so dropouts do not punch holes in masks."""

    # --- Randomness -----------------------------------------------------------------------------------
    seed: int = 0
    """Seed of the table plane's subsample and of open3d's RANSAC: the same frame gives the same plane."""
