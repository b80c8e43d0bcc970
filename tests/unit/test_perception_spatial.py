"""Spatial relations resolved in 3D on crafted RGB-D scenes (a deterministic stub names colours)."""

from __future__ import annotations

import numpy as np
import pytest

from core.detection import Relation
from perception import Detector
from perception.models.attributes import name_color
from perception.spatial import lateral, nth_target_probabilities, resolve
from sim.synthetic import SyntheticObject as Obj
from sim.synthetic import mask_iou, render_scene

COLORS = ("red", "green", "blue", "yellow")

# Camera at (0, -0.55, 0.6) looking at the origin: image right = world +x, nearer = smaller y.
SCENE = [
    Obj.on_table("box", (-0.15, 0.0), (0.04, 0.04, 0.04), (220, 30, 30)),     # 0 red, left, small
    Obj.on_table("box", (0.0, 0.0), (0.06, 0.06, 0.06), (220, 30, 30)),       # 1 red, middle, large
    Obj.on_table("box", (0.15, 0.0), (0.05, 0.05, 0.05), (220, 30, 30)),      # 2 red, right, medium
    Obj.on_table("box", (0.05, -0.15), (0.03, 0.03, 0.03), (220, 30, 30)),    # 3 red, nearest, smallest
    Obj.on_table("cylinder", (0.07, 0.1), (0.04, 0.04, 0.06), (30, 40, 220)),  # 4 blue
]


class ColourStub:
    """Deterministic encoder: a crop 'is' its named colour; a phrase fits a crop when it names no
    colour or the crop's colour. Calibrated (scores 0 or 1), so the threshold is exact."""

    name = "colour-stub"
    logit_scale = 10.0
    default_threshold = 0.5

    def embed_texts(self, texts):
        return np.stack([self._vec(t) for t in texts]).astype(np.float32)

    def embed_crops(self, crops):
        out = []
        for c in crops:
            v = np.zeros(len(COLORS) + 1, np.float32)
            col = name_color(c.proposal.colors)
            v[COLORS.index(col) if col in COLORS else -1] = 1.0
            out.append(v)
        return np.stack(out)

    def _vec(self, text):
        v = np.full(len(COLORS) + 1, 0.1, np.float32)
        for i, c in enumerate(COLORS):
            if c in text.split():
                v[i] = 1.0
        return v / np.linalg.norm(v)

    def calibrated_scores(self, crop_emb, query):
        named = [i for i, c in enumerate(COLORS) if c in query.split()]
        if not named:
            return np.ones(len(crop_emb))
        return crop_emb[:, named].max(axis=1).astype(np.float64)


@pytest.fixture(scope="module")
def scene():
    frame, masks = render_scene(SCENE)
    return frame, masks


def _which(result, masks):
    assert result.best is not None, result.relation_notes
    ious = [mask_iou(result.best.proposal.mask, m) for m in masks]
    assert max(ious) > 0.8
    return int(np.argmax(ious))


@pytest.mark.parametrize(
    "query, expected",
    [
        ("the leftmost red cube", 0),
        ("the red object on the right", 2),
        ("the second red object from the left", 1),
        ("the 2nd red object from the right", 3),
        ("the largest red object", 1),
        ("the smallest red object", 3),
        ("the second largest red object", 2),
        ("the nearest red object", 3),
        ("the farthest object", 4),
        ("the red object to the right of the blue cylinder", 2),
        ("the red object left of the blue cylinder", 1),  # 0, 1, 3 are left of it; 1 is closest
        ("the red object next to the blue cylinder", 1),
        ("the object behind the red object on the left", 4),
        ("the red object in front of the blue cylinder", 1),  # all reds are; the closest to it
        ("the blue one", 4),
    ],
)
def test_relations_pick_the_right_object(scene, query, expected):
    frame, masks = scene
    det = Detector(ColourStub())
    result = det.detect(frame, query)
    assert _which(result, masks) == expected, (result.parse.describe(), result.relation_notes)
    assert result.parse.relations == [r.describe() for r in result.parse.spatial]


def test_in_the_tray_needs_a_region_and_uses_it(scene):
    frame, masks = scene
    det = Detector(ColourStub())
    r = det.detect(frame, "the red object in the tray")
    assert any("unresolved" in n for n in r.relation_notes)  # no region known: said, not guessed
    det.regions["tray"] = ((0.1, -0.05, 0.0), (0.2, 0.05, 0.2))
    r = det.detect(frame, "the red object in the tray")
    assert _which(r, masks) == 2
    det.regions["tray"] = ((0.5, 0.5, 0.0), (0.6, 0.6, 0.2))
    r = det.detect(frame, "the red cube in the tray")
    assert r.detections == [] and any("0 candidate" in n for n in r.relation_notes)


def test_unsatisfiable_relations_name_no_object(scene):
    frame, _ = scene
    det = Detector(ColourStub())
    r = det.detect(frame, "the red object left of the green duck")
    assert r.detections == [] and "not found" in " ".join(r.relation_notes)
    r = det.detect(frame, "the fifth red object from the left")
    assert r.detections == [] and "only 4" in " ".join(r.relation_notes)
    r = det.detect(frame, "the blue object left of the red object on the left")
    assert r.detections == []
    assert len(r.all_scores) == len(SCENE)  # the scores are still there for display


def test_left_and_right_are_the_camera_view_in_3d(scene):
    frame, _ = scene
    props = Detector(ColourStub()).detect(frame, "object").proposals
    xs = [lateral(p, frame.cam_to_world) for p in props]
    world_x = [p.center[0] for p in props]
    assert np.argsort(xs).tolist() == np.argsort(world_x).tolist()
    # a camera looking the other way flips left and right
    flipped = frame.cam_to_world.copy()
    flipped[:3, 0] *= -1
    a = resolve(props, [Relation("leftmost")], frame.cam_to_world).order[0]
    b = resolve(props, [Relation("rightmost")], flipped).order[0]
    assert a == b


def test_resolve_with_given_candidates_and_reference():
    # ground-truth naming path used by the benchmark: candidates and reference handed in directly
    frame, masks = render_scene(SCENE)
    props = Detector(ColourStub()).detect(frame, "object").proposals
    by_gt = [max(props, key=lambda p: mask_iou(p.mask, m)) for m in masks]
    cands = by_gt[:4]
    res = resolve(cands, [Relation("next_to", reference="blue cylinder")], frame.cam_to_world, lambda _: by_gt[4])
    assert res.order[0] == 1
    res = resolve(cands, [Relation("leftmost", rank=3)], frame.cam_to_world)
    assert res.order[0] == 3  # x order: -0.15 (0), 0.0 (1), 0.05 (3), 0.15 (2)


def test_the_nth_target_weighs_each_candidate_by_its_fit():
    # certain candidates: the n-th in the order, as without fits
    assert nth_target_probabilities([1.0, 1.0, 1.0], 2).tolist() == [0.0, 1.0, 0.0]
    # first: its own fit, then each later one's times the chance none before it fits
    assert nth_target_probabilities([0.1, 0.9], 1) == pytest.approx([0.1, 0.9 * 0.9])
    # second: exactly one of those before it fits
    assert nth_target_probabilities([0.5, 0.5, 1.0], 2) == pytest.approx([0.0, 0.25, 0.5])
    # they are the probabilities of disjoint events: never more than one in total
    rng = np.random.default_rng(0)
    for _ in range(20):
        fits = rng.uniform(size=6)
        for rank in (1, 2, 3):
            assert 0.0 <= nth_target_probabilities(fits, rank).sum() <= 1.0 + 1e-12


def test_a_ranking_chooses_the_candidate_most_probably_asked_for():
    frame, masks = render_scene(SCENE)
    props = Detector(ColourStub()).detect(frame, "object").proposals
    by_gt = [max(props, key=lambda p: mask_iou(p.mask, m)) for m in masks]
    cands = [by_gt[0], by_gt[1], by_gt[2]]  # left to right
    leftmost = [Relation("leftmost")]
    assert resolve(cands, leftmost, frame.cam_to_world).order[0] == 0  # geometry alone
    # the leftmost barely fits the query: the next one, which surely does, is the likelier answer
    res = resolve(cands, leftmost, frame.cam_to_world, fits=[0.1, 0.9, 0.9])
    assert res.order == [1, 0, 2] and "weighed" in res.notes[-1]
    # a fit as good as the others' keeps geometry's answer
    assert resolve(cands, leftmost, frame.cam_to_world, fits=[0.8, 0.9, 0.9]).order[0] == 0
    # the same for the candidate nearest a reference
    near = [Relation("next_to", reference="blue cylinder")]
    assert resolve(cands, near, frame.cam_to_world, lambda _: by_gt[4]).order[0] == 1
    assert resolve(cands, near, frame.cam_to_world, lambda _: by_gt[4], fits=[0.9, 0.05, 0.9]).order[0] != 1


def test_a_generic_noun_lets_geometry_alone_choose(scene):
    class Blind(ColourStub):
        def calibrated_scores(self, crop_emb, query):
            return np.zeros(len(crop_emb))  # recognises nothing

    frame, masks = scene
    det = Detector(Blind())
    assert det.detect(frame, "the red cube").detections == []
    assert _which(det.detect(frame, "the leftmost object"), masks) == 0
    assert _which(det.detect(frame, "the farthest one"), masks) == 4
    assert _which(det.detect(frame, "the second thing from the right"), masks) == 4  # the blue cylinder (x 0.07)


def test_colour_plus_generic_noun_uses_a_class_bank_when_the_encoder_has_one(scene):
    class Banked(ColourStub):
        def __init__(self):
            objects = [{"prompt": f"{c} cube", "kind": "object"} for c in COLORS]
            self.bank = {"classes": [*objects, {"prompt": "table", "kind": "background"}]}

        def calibrated_scores(self, crop_emb, query):
            return np.zeros(len(crop_emb))  # cannot read "red object" itself

        def class_posterior(self, crop_emb):
            return np.c_[crop_emb[:, : len(COLORS)], crop_emb[:, -1:]]

    frame, masks = scene
    det = Detector(Banked())
    assert _which(det.detect(frame, "the leftmost red object"), masks) == 0
    assert _which(det.detect(frame, "the blue thing"), masks) == 4
    assert det.detect(frame, "the shiny object").detections == []  # modifiers the bank does not know


def test_topmost_and_lowest_read_the_objects_tops():
    pile = [
        Obj.on_table("box", (0.0, 0.1), (0.08, 0.08, 0.04), (30, 180, 40)),       # 0 green, top 4 cm
        Obj("box", (0.0, 0.1, 0.06), (0.04, 0.04, 0.04), (230, 220, 40)),          # 1 yellow, on it: top 8 cm
        Obj.on_table("box", (-0.15, 0.0), (0.05, 0.05, 0.06), (220, 30, 30)),     # 2 red, top 6 cm
    ]
    frame, masks = render_scene(pile)
    det = Detector(ColourStub())
    assert _which(det.detect(frame, "the topmost object"), masks) == 1
    assert _which(det.detect(frame, "the highest one"), masks) == 1
    assert _which(det.detect(frame, "the lowest object"), masks) == 0
    assert _which(det.detect(frame, "the second highest object"), masks) == 2


def test_a_reference_that_names_a_region_is_the_region(scene):
    frame, masks = scene
    det = Detector(ColourStub())
    r = det.detect(frame, "the object nearest the tray")
    assert r.detections == [] and "no 'tray' region" in " ".join(r.relation_notes)  # said, not guessed
    det.regions["tray"] = ((0.25, -0.05, 0.0), (0.35, 0.05, 0.1))  # right of the scene
    assert _which(det.detect(frame, "the object nearest the tray"), masks) == 2
    assert _which(det.detect(frame, "the one closest to the bin"), masks) == 2
    assert _which(det.detect(frame, "the red object left of the tray"), masks) == 2  # all are; nearest it
    det.regions["tray"] = ((-0.35, -0.05, 0.0), (-0.25, 0.05, 0.1))  # left of the scene
    assert _which(det.detect(frame, "the object nearest the tray"), masks) == 0


def test_colour_of_an_unseen_object_is_measured_against_the_rendered_palette():
    from perception.detector import measured_colour_posterior

    palette = {"red": (0.75, 0.09, 0.09), "green": (0.09, 0.56, 0.13), "blue": (0.09, 0.22, 0.75),
               "purple": (0.44, 0.13, 0.62), "gray": (0.43, 0.43, 0.43)}

    class PaletteStub(ColourStub):
        """A class-bank encoder that reads no colour the stub palette lacks (no purple, no gray)."""

        def __init__(self):
            self.config = {"palette": palette}
            objects = [{"prompt": f"{c} cube", "kind": "object"} for c in COLORS]
            self.bank = {"classes": [*objects, {"prompt": "table", "kind": "background"}]}

        def class_posterior(self, crop_emb):
            return np.c_[crop_emb[:, : len(COLORS)], crop_emb[:, -1:] * 0.0]

    # Object colours between the palette's: a purple nobody trained on, a bluish gray.
    objs = [
        Obj.on_table("box", (-0.12, 0.0), (0.05, 0.05, 0.05), (120, 40, 175)),   # 0 purple-ish
        Obj.on_table("box", (0.0, 0.0), (0.05, 0.05, 0.05), (120, 125, 135)),    # 1 gray-ish
        Obj.on_table("box", (0.12, 0.0), (0.05, 0.05, 0.05), (30, 70, 210)),     # 2 blue
    ]
    frame, masks = render_scene(objs)
    det = Detector(PaletteStub())
    assert _which(det.detect(frame, "the purple object"), masks) == 0
    assert _which(det.detect(frame, "the grey thing"), masks) == 1
    assert _which(det.detect(frame, "the blue one"), masks) == 2
    assert det.detect(frame, "the green object").detections == []
    post = measured_colour_posterior([np.array([[190, 23, 23]] * 10, np.uint8), np.zeros((0, 3), np.uint8)], palette)
    assert post.shape == (2, len(palette)) and np.allclose(post.sum(axis=1), 1.0)
    assert list(palette)[int(np.argmax(post[0]))] == "red" and np.allclose(post[1], 1 / len(palette))
