"""The NOCS predictor that ships with the package: small, loadable, the documented network, and
accurate on objects it never saw (a generated scene with held-out seeds and shapes)."""

import numpy as np
import pytest

from mvrope.objects.nocs_checkpoint import shipped_checkpoint_path
from mvrope.objects.nocs_net import NocsNetConfig
from mvrope.objects.nocs_predictor import NocsPredictor
from mvrope.types import CATEGORIES
from mvrope.io.sequence_folder import SequenceFolder
from sim.config import scene_config_from_dict
from sim.generator import generate_sequence
from training.nocs_dataset import SYMMETRIC_IDS

MAX_SHIPPED_BYTES = 20 * 2**20
"""Issue 12: the checkpoint in the repository stays under 20 MB."""
MEAN_ERROR_BOUND = 0.025
"""Mean |NOCS error| per instance (box diagonals) on the held-out scene below: the shipped
checkpoint measured 0.019 (15 instances; the ones before it 0.020, 0.022 and 0.029), an untrained network 0.31. A
retrained checkpoint that lands more than a third worse than the shipped one fails here."""
SHIPPED_SEGMENTATION_CHANNELS = 24
"""The shipped checkpoint carries the instance-segmentation head (scripts/train_segmenter.sh)."""
MASK_AP50_BOUND = 75.0
"""COCO mask AP50 (%) of the shipped segmentation head on the held-out scene below, instances of
MIN_INSTANCE_PIXELS or more: the mean over its four classes, so each counts 25 points. Measured
91.6 (bottle, bowl and camera 100, the can 66; the head before 75.0, its can 0: read as a bottle);
a head no better than the one before it (75.0: one class lost) fails."""


def test_shipped_checkpoint_is_small_and_is_the_documented_network():
    path = shipped_checkpoint_path()
    assert path.is_file() and path.stat().st_size < MAX_SHIPPED_BYTES
    predictor = NocsPredictor.load(device="cpu")
    assert predictor.config == NocsNetConfig(segmentation_channels=SHIPPED_SEGMENTATION_CHANNELS)
    assert predictor.can_segment
    assert predictor.info["steps"] > 0 and "single_view" in predictor.info["scores"]


@pytest.fixture(scope="module")
def held_out_sequence(tmp_path_factory):
    config = scene_config_from_dict({"seed": 4242, "frames": 3, "objects": {"count": [5, 6]},
                                     "camera": {"trajectory": "orbit", "sweep_deg": 30.0}})
    out = tmp_path_factory.mktemp("held-out") / "seq"
    generate_sequence(config, out)
    return SequenceFolder(out)


def _instance_error(pred: np.ndarray, truth: np.ndarray, symmetric: bool) -> float:
    """Mean |NOCS error| over an instance's pixels (box diagonals), the best turn about y for a
    symmetric shape (as the training loss and the evaluation treat it)."""
    import torch

    from training.nocs_loss import symmetric_l1_loss

    p = torch.from_numpy(pred.T[None, :, None, :].astype(np.float32))  # (1, 3, 1, P)
    t = torch.from_numpy(truth.T[None, :, None, :].astype(np.float32))
    return float(symmetric_l1_loss(p, t, torch.ones(1, 1, pred.shape[0]), torch.tensor([symmetric]))[0])


def _mean_error(predictor: NocsPredictor, sequence: SequenceFolder) -> tuple[float, int]:
    errors = []
    for index in range(len(sequence)):
        frame = sequence.frame(index)
        ids = [i.inst_id for i in frame.instances]
        classes = [i.class_id for i in frame.instances]
        nocs = predictor.predict(frame.color_rgb, frame.mask, ids, classes)
        for inst in frame.instances:
            on = frame.mask == inst.inst_id
            if on.sum() < 400:  # a sliver at the border: no shape to read
                continue
            symmetric = inst.class_id in SYMMETRIC_IDS or (CATEGORIES[inst.class_id - 1] == "mug"
                                                           and not inst.handle_visible)
            errors.append(_instance_error(nocs[on], frame.nocs[on], symmetric))
    return float(np.mean(errors)), len(errors)


def test_shipped_predictor_maps_held_out_objects_close_to_the_truth(held_out_sequence):
    error, n = _mean_error(NocsPredictor.load(device="cpu"), held_out_sequence)
    print(f"mean |NOCS error| {error:.4f} over {n} instances")
    assert n >= 10 and error < MEAN_ERROR_BOUND


def test_an_untrained_network_is_far_outside_the_bound(held_out_sequence):
    import torch

    from mvrope.objects.nocs_net import NocsNet

    torch.manual_seed(0)
    error, _ = _mean_error(NocsPredictor(NocsNet(NocsNetConfig())), held_out_sequence)
    print(f"untrained: mean |NOCS error| {error:.4f}")
    assert error > 2 * MEAN_ERROR_BOUND


def test_shipped_segmenter_finds_held_out_instances(held_out_sequence):
    from mvrope.eval.mask_ap import MaskAP
    from training.nocs_dataset import MIN_INSTANCE_PIXELS

    predictor = NocsPredictor.load(device="cpu")
    scores = MaskAP()
    for index in range(len(held_out_sequence)):
        frame = held_out_sequence.frame(index)
        instances, nocs = predictor.segment_and_predict(frame.color_rgb, frame.depth_m)
        truth = [(frame.mask == i.inst_id, i.class_id) for i in frame.instances]
        truth = [(m, c) for m, c in truth if m.sum() >= MIN_INSTANCE_PIXELS]
        predicted = [instances.mask == i for i in instances.instance_ids]
        scores.add([m for m, _ in truth], [c for _, c in truth], predicted, instances.class_ids, instances.scores)
        on = np.isin(instances.mask, instances.instance_ids)
        assert np.isfinite(nocs[on]).all() and np.isnan(nocs[~on]).all()
    summary = scores.summary()
    print(f"mask AP50 {summary['ap50']:.1f}, AP {summary['ap']:.1f} over {summary['n_gt']} instances; "
          f"per class {summary['per_class']}")
    assert summary["n_gt"] >= 10 and summary["ap50"] > MASK_AP50_BOUND
