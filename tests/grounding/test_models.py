"""The real model backends (SAM, DINOv2 through transformers) on tiny randomly initialised models
that the tests build and save locally: loading is `from_pretrained` on a folder, as with real
weights; the outputs' contracts are checked, not their quality."""

from __future__ import annotations

import numpy as np
import pytest

transformers = pytest.importorskip("transformers")

from vls.grounding.camera import GroundingError, RGBDFrame, intrinsics  # noqa: E402
from vls.grounding.features import ColorFeatures, Dinov2Features  # noqa: E402
from vls.grounding.pipeline import Grounder  # noqa: E402
from vls.grounding.segmentation import (  # noqa: E402
    SamSegmenter,
    SimulatorBoxes,
    SimulatorSegmenter,
    filter_masks,
)


@pytest.fixture(scope="module")
def tiny_sam(tmp_path_factory):
    import torch
    from transformers import SamConfig, SamImageProcessor, SamModel, SamProcessor

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sam")
    vision = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_dim=64,
                  output_channels=32, image_size=64, patch_size=8, global_attn_indexes=[1],
                  window_size=4, num_pos_feats=16)
    prompt = dict(hidden_size=32, image_size=64, patch_size=8, mask_input_channels=4)
    decoder = dict(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, mlp_dim=64,
                   iou_head_hidden_dim=32)
    SamModel(SamConfig(vision_config=vision, prompt_encoder_config=prompt,
                       mask_decoder_config=decoder)).save_pretrained(path)
    SamProcessor(SamImageProcessor(size={"longest_edge": 64},
                                   pad_size={"height": 64, "width": 64})).save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def tiny_dinov2(tmp_path_factory):
    import torch
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("dinov2")
    Dinov2Model(Dinov2Config(hidden_size=24, num_hidden_layers=2, num_attention_heads=2,
                             intermediate_size=48, patch_size=14, image_size=56)
                ).save_pretrained(path)
    return path


def scene(h=48, w=64):
    """A flat floor 1 m below a camera looking down, with a 'cube' (segmentation id 1)."""
    rgb = np.full((h, w, 3), 90, np.uint8)
    seg = np.full((h, w), -1, np.int32)
    seg[15:30, 20:40] = 1
    rgb[seg == 1] = (200, 30, 30)
    depth = np.full((h, w), 1.0, np.float32)
    depth[seg == 1] = 0.96
    return RGBDFrame(rgb, depth, intrinsics(60.0, w, h), np.eye(4), seg, "top")


def test_dinov2_features_are_dense_per_pixel(tiny_dinov2):
    feats = Dinov2Features(tiny_dinov2, size=56)
    out = feats.features(scene().rgb)
    assert out.shape == (48, 64, 24) and out.dtype == np.float32 and np.isfinite(out).all()
    assert out.std(axis=(0, 1)).max() > 0  # not a constant map
    assert ColorFeatures().features(scene().rgb).shape == (48, 64, ColorFeatures.dim)
    with pytest.raises(GroundingError, match="uint8"):
        feats.features(np.zeros((4, 4, 3), np.float32))


def test_sam_with_box_prompts_and_automatic_masks(tiny_sam):
    frame = scene()
    boxes = SimulatorBoxes(SimulatorSegmenter({1: "cube"}), min_pixels=4)
    assert boxes.boxes(frame, None) == {"cube": (20.0, 15.0, 40.0, 30.0)}
    sam = SamSegmenter(tiny_sam, boxes=boxes, min_score=-1e9)
    masks = sam.segment(frame)
    assert [m.label for m in masks] == ["cube"] and masks[0].mask.shape == frame.shape
    assert masks[0].mask.dtype == bool
    auto = SamSegmenter(tiny_sam, grid=3, min_score=-1e9).segment(frame)
    assert auto and all(m.label.startswith("object ") and m.mask.shape == frame.shape
                        for m in auto)
    # random weights: whatever SAM returns must come out of the pipeline cleanly
    kept = filter_masks(auto, frame.shape, min_pixels=1, max_fraction=1.0)
    assert len(kept) == len([m for m in auto if m.pixels >= 1])


def test_sam_and_dinov2_drive_the_whole_pipeline(tiny_sam, tiny_dinov2):
    frame = scene()
    boxes = SimulatorBoxes(SimulatorSegmenter({1: "cube"}), min_pixels=4)
    grounder = Grounder(SamSegmenter(tiny_sam, boxes=boxes, min_score=-1e9),
                        Dinov2Features(tiny_dinov2, size=56), min_pixels=1, max_fraction=1.0)
    result = grounder.ground([frame], ["cube"])  # seeded random SAM: a large blob
    mask = result.masks["top"][0].mask
    assert result.keypoints[0].label == "cube" and 2 <= len(result.keypoints) <= 5
    observed = frame.points(mask)
    for k in result.keypoints[1:]:  # surface keypoints are points of SAM's mask
        assert np.linalg.norm(observed - np.array(k.xyz), axis=1).min() < 1e-9


def test_missing_weights_are_a_clear_error(tmp_path):
    with pytest.raises(GroundingError, match="cannot load SAM"):
        SamSegmenter(tmp_path / "nothing")
    with pytest.raises(GroundingError, match="cannot load DINOv2"):
        Dinov2Features(tmp_path / "nothing")


@pytest.fixture(scope="module")
def tiny_owl(tmp_path_factory):
    import json

    import torch
    from transformers import (
        CLIPTokenizer,
        Owlv2Config,
        Owlv2ForObjectDetection,
        Owlv2ImageProcessor,
        Owlv2Processor,
    )

    path = tmp_path_factory.mktemp("owlv2")
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in "abcdefghijklmnopqrstuvwxyz":
        vocab[c], vocab[c + "</w>"] = len(vocab), len(vocab) + 1
    (path / "vocab.json").write_text(json.dumps(vocab))
    (path / "merges.txt").write_text("#version: 0.2\n")
    tok = CLIPTokenizer(str(path / "vocab.json"), str(path / "merges.txt"),
                        pad_token="<|endoftext|>")
    torch.manual_seed(0)
    small = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2)
    model = Owlv2ForObjectDetection(Owlv2Config(
        text_config=dict(vocab_size=len(vocab), max_position_embeddings=16, **small),
        vision_config=dict(image_size=64, patch_size=16, **small), projection_dim=32))
    with torch.no_grad():  # random heads saturate; zeroed last layers give OWLv2's prior grid
        for p in (*model.box_head.dense2.parameters(), *model.class_head.logit_shift.parameters(),
                  *model.class_head.logit_scale.parameters()):
            p.zero_()
    model.save_pretrained(path)
    Owlv2Processor(image_processor=Owlv2ImageProcessor(size={"height": 64, "width": 64}),
                   tokenizer=tok).save_pretrained(path)
    return path


def test_owlv2_boxes_prompt_sam(tiny_owl, tiny_sam):
    from vls.grounding.detection import OwlDetector

    frame = scene()
    det = OwlDetector(tiny_owl, threshold=0.0)
    boxes = det.boxes(frame, ["red cube", "button"])
    assert set(boxes) == {"red cube", "button"}
    for u0, v0, u1, v1 in boxes.values():
        assert 0 <= u0 < u1 <= 64 and 0 <= v0 < v1 <= 48
    assert OwlDetector(tiny_owl, threshold=1.01).boxes(frame, ["red cube"]) == {}
    masks = SamSegmenter(tiny_sam, boxes=det, min_score=-1e9).segment(frame, ["red cube"])
    assert [m.label for m in masks] == ["red cube"]
    with pytest.raises(GroundingError, match="labels"):
        det.boxes(frame, None)
    with pytest.raises(GroundingError, match="cannot load OWLv2"):
        OwlDetector(tiny_owl / "missing")


def test_ground_cli_with_real_backends(tiny_sam, tiny_dinov2, tmp_path, capsys):
    """The CLI loads both models from folders and runs them on a rendered scene; a random SAM's
    masks all fall under the score / size filters, which must end in a clear error."""
    from vls.cli import main

    rc = main(["ground", "--seed", "0", "--segmenter", f"sam:{tiny_sam}", "--features",
               f"dinov2:{tiny_dinov2}", "--out", str(tmp_path), "--json"])
    assert rc == 1 and "no object in view got keypoints" in capsys.readouterr().err
    assert main(["ground", "--segmenter", "sam:/no/such/folder", "--out", str(tmp_path)]) == 1
    assert "cannot load SAM" in capsys.readouterr().err
    assert main(["ground", "--segmenter", f"sam:{tiny_sam}", "--boxes", "magic",
                 "--out", str(tmp_path)]) == 1
    assert "--boxes" in capsys.readouterr().err
