"""Fuzzing every format the project reads: start from a small valid file, damage it (hypothesis
strategies in mutations.py), and read it as a user would. The reader must either read it or raise
MvropeError (one line); any other exception, or an input taking over 2 s, is a failure.

Profiles (fuzz_settings.py): ``ci`` by default, ``MVROPE_FUZZ=long`` for 10,000 inputs per format
(benchmarks/fuzz_long.py). Each crash the fuzzer found is an ``@example`` of its format's test.
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import tempfile
from pathlib import Path

import numpy as np
import yaml
from hypothesis import example, given
from hypothesis import strategies as st

from fuzz_folders import (H, SCENE_TOML, W, gt_dict, result_dict, tum_trajectory_text, write_euroc,
                          write_mask_folder, write_nocs_real, write_project_sequence, write_tum_rgbd)
from fuzz_settings import FUZZ, reads_or_refuses
from mutations import (damaged_text, images, json_values, mutated_bytes, mutated_document, pickle_values,
                       png_bytes, toml_values)
from mvrope.io.mask_folder import MaskFolder
from mvrope.io.nocs_results import load_results
from mvrope.io.readers import read_sequence
from mvrope.io.readers.nocs_dataset import read_nocs_meta
from mvrope.io.sequence_folder import read_gt_pickle, read_meta
from mvrope.io.tum import read_tum
from sim.config import load_scene_config, scene_config_from_dict


@contextlib.contextmanager
def replaced(path: Path, content: bytes | None):
    """``path`` holds ``content`` (None: the file is missing) inside the block, its original after."""
    original = path.read_bytes()
    try:
        if content is None:
            path.unlink()
        else:
            path.write_bytes(content)
        yield path
    finally:
        path.write_bytes(original)


def read_every_frame(path: Path, kind: str, **options) -> None:
    sequence = read_sequence(path, kind=kind, **options)
    for index in range(len(sequence)):
        sequence.frame(index)


def damaged_file(files: dict[str, bytes], structured=None) -> st.SearchStrategy[tuple[str, bytes | None]]:
    """(name, new content or None) for one of ``files``: byte/line damage, removal, or ``structured``
    (a function name -> strategy of whole new contents, or None where it has none)."""
    choices = []
    for name, data in files.items():
        options = [damaged_text(data), st.none()]
        if structured is not None and structured(name) is not None:
            options.append(structured(name))
        choices.append(st.tuples(st.just(name), st.one_of(*options)))
    return st.one_of(*choices)


# ---------------------------------------------------------------------------------------------
# Scene TOML

def _toml_dumps(doc: dict) -> str:
    """A small TOML writer for the scene's shape (tables, arrays of tables, scalars, arrays)."""
    def key(k):
        return json.dumps(k, ensure_ascii=False)

    def scalar(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float) and v != v:
            return "nan"
        if isinstance(v, float) and abs(v) == float("inf"):
            return "inf" if v > 0 else "-inf"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return key(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{key(k)} = {scalar(x)}" for k, x in v.items()) + "}"
        return v.isoformat()

    lines, tables = [], []
    for k, value in doc.items():
        if isinstance(value, dict):
            tables.append((f"[{key(k)}]", value))
        elif isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            tables.extend((f"[[{key(k)}]]", v) for v in value)
        else:
            lines.append(f"{key(k)} = {scalar(value)}")
    for header, table in tables:
        lines.append(header)
        lines.extend(f"{key(k)} = {scalar(v)}" for k, v in table.items())
    return "\n".join(lines) + "\n"


def _scene_doc() -> dict:
    import tomllib
    return tomllib.loads(SCENE_TOML)


SCENE_KEYS = ["seed", "frames", "objects", "object", "camera", "table", "lighting", "clutter", "render", "physics",
              "sensors", "count", "categories", "category", "mesh", "up", "front", "size", "width", "height",
              "fx", "fy", "cx", "cy", "hfov_deg", "fps", "trajectory", "depth", "stereo", "imu", "depth_params",
              "imu_params", "noise_scale", "rate_hz", "stereo_baseline_m"]


@FUZZ
@given(st.one_of(
    st.tuples(st.just("file"), damaged_text(SCENE_TOML.encode())),
    st.tuples(st.just("dict"), mutated_document(_scene_doc(), toml_values, SCENE_KEYS)),
    st.tuples(st.just("file"), mutated_document(_scene_doc(), toml_values, SCENE_KEYS).map(
        lambda d: _toml_dumps(d if isinstance(d, dict) else {"value": d}).encode()))))
@example(("dict", []))
@example(("dict", {"\n": False}))
@example(("dict", {"camera": {"fps\n": 1}}))
@example(("file", b'[camera]\n"x\\ny" = 1\n'))
@example(("file", b"seed = " + b"1" * 5000 + b"\n"))
@example(("file", b"a = " + b"[" * 5000))
def test_fuzz_scene_toml(case):
    kind, value = case
    if kind == "dict":
        reads_or_refuses("scene_toml", lambda: scene_config_from_dict(value, source="fuzz.toml"))
        return
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.toml"
        path.write_bytes(value)
        reads_or_refuses("scene_toml", lambda: load_scene_config(path))


# ---------------------------------------------------------------------------------------------
# The project's sequence folder: sequence.json, objects.json, meta.txt, PNGs, gt pickles

_TEMPLATES: dict[tuple[int, str], Path] = {}
_TMP: dict[int, tempfile.TemporaryDirectory] = {}


def template(name: str, write) -> Path:
    """A valid folder written once per process (the tests restore every file they damage; each
    process has its own, so parallel runs do not damage each other's)."""
    pid = os.getpid()
    if pid not in _TMP:
        _TMP[pid] = tempfile.TemporaryDirectory(prefix="mvrope-fuzz-")
    if (pid, name) not in _TEMPLATES:
        _TEMPLATES[pid, name] = write(Path(_TMP[pid].name) / name)
    return _TEMPLATES[pid, name]


def project_sequence() -> Path:
    return template("seq", write_project_sequence)


SEQUENCE_KEYS = ["schema", "intrinsics", "fx", "fy", "cx", "cy", "width", "height", "depth_scale", "timestamps",
                 "T_cam_imu", "T_left_right", "sensors", "seed", "scene"]


def _json_file_case(name: str):
    seq = project_sequence()
    raw = (seq / name).read_bytes()
    doc = json.loads(raw)
    return st.one_of(
        damaged_text(raw), st.none(),
        mutated_document(doc, json_values, SEQUENCE_KEYS).map(lambda d: json.dumps(d).encode()))


@FUZZ
@given(st.deferred(lambda: _json_file_case("sequence.json")))
@example(b'{"intrinsics": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 16, "height": 12}, '
         b'"depth_scale": 1000, "timestamps": "01"}')
@example(b'{"intrinsics": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": Infinity, "height": 12}, '
         b'"depth_scale": 1000, "timestamps": [0, 0.1]}')
@example(b'{"intrinsics": {"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 16, "height": 12}, '
         b'"depth_scale": ' + b'9' * 400 + b', "timestamps": [0, 0.1]}')
@example(b'{"depth_scale": ' + b"1" * 5000 + b"}")
@example(b"[" * 5000)
def test_fuzz_sequence_json(content):
    seq = project_sequence()
    with replaced(seq / "sequence.json", content):
        reads_or_refuses("sequence_json", lambda: read_every_frame(seq, "mvrope"))


@FUZZ
@given(st.deferred(lambda: _json_file_case("objects.json")))
def test_fuzz_objects_json(content):
    seq = project_sequence()
    with replaced(seq / "objects.json", content):
        reads_or_refuses("objects_json", lambda: read_every_frame(seq, "mvrope"))


def _meta_targets():
    seq, masks = project_sequence(), template("masks", write_mask_folder)
    nocs = template("nocs", lambda p: write_nocs_real(p / "scene_1", p / "gts")[0].parent)
    return seq, masks, nocs / "scene_1"


@FUZZ
@given(st.sampled_from(["sequence", "masks", "nocs"]),
       st.one_of(damaged_text(b"1 6 mug_test\n"), damaged_text(b"1 6 mug_daniel_norm\n2 4 can_arizona_tea_norm\n"),
                 st.binary(max_size=40)))
@example("sequence", b"1 6 mug_\xff\n")
@example("masks", b"\x80 6\n")
@example("sequence", b"300 6 mug\n")
def test_fuzz_meta_txt(where, content):
    seq, masks, nocs = _meta_targets()
    if where == "sequence":
        with replaced(seq / "0001_meta.txt", content):
            reads_or_refuses("meta_txt", lambda: (read_meta(seq / "0001_meta.txt"), read_every_frame(seq, "mvrope")))
    elif where == "masks":
        with replaced(masks / "0000_meta.txt", content):
            reads_or_refuses("meta_txt", lambda: MaskFolder(masks).load(0, (H, W)))
    else:
        with replaced(nocs / "0000_meta.txt", content):
            reads_or_refuses("meta_txt", lambda: (read_nocs_meta(nocs / "0000_meta.txt"),
                                                   read_every_frame(nocs, "nocs", gt_dir=nocs.parent / "gts")))


def _png_case(suffix: str):
    """A PNG of the project folder or the NOCS folder: damaged bytes, or another image entirely."""
    seq = project_sequence()
    raw = (seq / f"0000{suffix}").read_bytes()
    return st.tuples(st.sampled_from(["sequence", "nocs", "masks"] if suffix == "_mask.png" else
                                     ["sequence", "nocs"] if suffix != "_right.png" else ["sequence"]),
                     st.one_of(mutated_bytes(raw), st.none(), images(H, W).map(png_bytes)))


def _fuzz_png(fmt, suffix, where, content):
    seq, masks, nocs = _meta_targets()
    folder = {"sequence": seq, "nocs": nocs, "masks": masks}[where]
    with replaced(folder / f"0000{suffix}", content):
        if where == "sequence":
            reads_or_refuses(fmt, lambda: read_every_frame(seq, "mvrope"))
        elif where == "nocs":
            reads_or_refuses(fmt, lambda: read_every_frame(nocs, "nocs", gt_dir=nocs.parent / "gts"))
        else:
            reads_or_refuses(fmt, lambda: MaskFolder(masks).load(0, (H, W)))


@FUZZ
@given(st.deferred(lambda: st.one_of(_png_case("_color.png"), _png_case("_right.png"))))
def test_fuzz_png_color(case):
    where, content = case
    _fuzz_png("png_color", "_color.png", where, content)


@FUZZ
@given(st.deferred(lambda: st.one_of(_png_case("_depth.png"),
                                      _png_case("_depth_gt.png").map(lambda c: ("sequence_gt", c[1])))))
def test_fuzz_png_depth(case):
    where, content = case
    if where == "sequence_gt":
        _fuzz_png("png_depth", "_depth_gt.png", "sequence", content)
    else:
        _fuzz_png("png_depth", "_depth.png", where, content)


@FUZZ
@given(st.deferred(lambda: _png_case("_mask.png")))
def test_fuzz_png_mask(case):
    _fuzz_png("png_mask", "_mask.png", *case)


@FUZZ
@given(st.deferred(lambda: _png_case("_coord.png")))
def test_fuzz_png_coord(case):
    _fuzz_png("png_coord", "_coord.png", *case)


# ---------------------------------------------------------------------------------------------
# Pickles

def _pickle_case(base: dict):
    raw = pickle.dumps(base, protocol=4)
    keys = list(base)
    return st.one_of(
        mutated_bytes(raw),
        st.builds(lambda proto, d: pickle.dumps(d, protocol=proto), st.integers(0, 5),
                  mutated_document(base, pickle_values, keys)),
        pickle_values.map(lambda v: pickle.dumps(v)))


@FUZZ
@given(_pickle_case(result_dict()))
@example(b"\x80\x04\x8c\x03os\n\x94\x8c\x07sys\ntem\x94\x93\x94.")  # STACK_GLOBAL, a newline in the name
def test_fuzz_result_pickle(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "0000.pkl"
        path.write_bytes(content)
        reads_or_refuses("result_pickle", lambda: load_results(path))


@FUZZ
@given(st.sampled_from(["sequence", "nocs"]), _pickle_case(gt_dict()))
@example("sequence", pickle.dumps({**gt_dict(), "gt_RTs": np.eye(4)}))
@example("sequence", pickle.dumps({**gt_dict(), "inst_ids": np.array([1, 2])}))
def test_fuzz_gt_pickle(where, content):
    seq, _, nocs = _meta_targets()
    if where == "sequence":
        with replaced(seq / "0000_gt.pkl", content):
            reads_or_refuses("gt_pickle", lambda: (read_gt_pickle(seq / "0000_gt.pkl"),
                                                    read_every_frame(seq, "mvrope")))
    else:
        gts = nocs.parent / "gts"
        with replaced(gts / "results_test_scene_1_0000.pkl", content):
            reads_or_refuses("gt_pickle", lambda: read_every_frame(nocs, "nocs", gt_dir=gts))


# ---------------------------------------------------------------------------------------------
# TUM trajectories and TUM RGB-D folders

@FUZZ
@given(damaged_text(tum_trajectory_text().encode()))
@example(b"0 0 0 0 1e200 0 0 1e200\n")
@example(b"0 0 0 0 1e308 1e308 1e308 1e308\n")
def test_fuzz_tum_trajectory(content):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "traj.txt"
        path.write_bytes(content)
        reads_or_refuses("tum_trajectory", lambda: read_tum(path))


def tum_folder() -> Path:
    return template("rgbd_dataset_freiburg1_xyz", write_tum_rgbd)


def _tum_rgbd_case():
    folder = tum_folder()
    return damaged_file({name: (folder / name).read_bytes()
                         for name in ("rgb.txt", "depth.txt", "groundtruth.txt", "accelerometer.txt")})


@FUZZ
@given(st.deferred(_tum_rgbd_case))
@example(("rgb.txt", b"1305031102.175304 " + b"1" * 400 + b".png\n"))  # ENAMETOOLONG
def test_fuzz_tum_rgbd_lists(case):
    name, content = case
    folder = tum_folder()
    with replaced(folder / name, content):
        reads_or_refuses("tum_rgbd_lists", lambda: read_every_frame(folder, "tum"))


# ---------------------------------------------------------------------------------------------
# EuRoC

def euroc_folder() -> Path:
    return template("MH_01_easy", write_euroc)


EUROC_CSV = ("mav0/cam0/data.csv", "mav0/cam1/data.csv", "mav0/imu0/data.csv",
             "mav0/state_groundtruth_estimate0/data.csv")
EUROC_YAML = ("mav0/cam0/sensor.yaml", "mav0/cam1/sensor.yaml", "mav0/imu0/sensor.yaml")
YAML_KEYS = ["T_BS", "rows", "cols", "data", "resolution", "intrinsics", "camera_model", "distortion_model",
             "distortion_coefficients", "rate_hz", "gyroscope_noise_density", "accelerometer_noise_density"]


@FUZZ
@given(st.deferred(lambda: damaged_file({n: (euroc_folder() / n).read_bytes() for n in EUROC_CSV})))
@example(("mav0/cam0/data.csv", b"99999999999999999999999,1.png\n"))
@example(("mav0/cam0/data.csv", b"1403636579763555584," + b"1" * 400 + b".png\n"))  # ENAMETOOLONG
@example(("mav0/state_groundtruth_estimate0/data.csv", b"99999999999999999999999,0,0,0,1,0,0,0\n"))
def test_fuzz_euroc_csv(case):
    name, content = case
    root = euroc_folder()
    with replaced(root / name, content):
        reads_or_refuses("euroc_csv", lambda: read_every_frame(root, "euroc"))


def _yaml_structured(name):
    text = (euroc_folder() / name).read_text()
    doc = yaml.safe_load(text.split("\n", 1)[1] if text.startswith("%YAML") else text)
    return mutated_document(doc, json_values, YAML_KEYS).map(lambda d: yaml.safe_dump(d).encode())


@FUZZ
@given(st.deferred(lambda: damaged_file({n: (euroc_folder() / n).read_bytes() for n in EUROC_YAML},
                                        structured=_yaml_structured)))
@example(("mav0/cam1/sensor.yaml", b"resolution: [32, 24]\nintrinsics: [20, 21, 7, 5]\nT_BS: {rows: 4, cols: 4, "
          b"data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\n"))
@example(("mav0/cam0/sensor.yaml", b"resolution: [16, 12]\nintrinsics: [20, 21, 7, 5]\nT_BS: {rows: 4, cols: 4, "
          b"data: [" + b"1" * 400 + b", 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\n"))
@example(("mav0/imu0/sensor.yaml", b"T_BS: {rows: 4, cols: 4, data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\n"
          b"gyroscope_noise_density: " + b"9" * 400 + b"\n"))
@example(("mav0/cam0/sensor.yaml", b"resolution: " + b"1" * 5000 + b"\n"))
@example(("mav0/cam0/sensor.yaml", b"[" * 5000))
@example(("mav0/cam0/sensor.yaml", b"resolution: [16384, 16384]\nintrinsics: [20, 21, 7, 5]\nT_BS: {rows: 4, cols: 4, "
          b"data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\n"))  # took 51 s: undistortion maps first
@example(("mav0/cam0/sensor.yaml", b'T_BS:\n  rows: 4\n  cols: "4\\n0.0"\n'))  # a multi-line error
@example(("mav0/cam0/sensor.yaml", b"resolution: [1e15, 12]\nintrinsics: [20, 21, 7, 5]\nT_BS: {rows: 4, cols: 4, "
          b"data: [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]}\n"))
def test_fuzz_euroc_yaml(case):
    name, content = case
    root = euroc_folder()
    with replaced(root / name, content):
        reads_or_refuses("euroc_yaml", lambda: read_every_frame(root, "euroc"))


# ---------------------------------------------------------------------------------------------
# NOCS REAL folders: any of its files

def _nocs_files() -> dict[str, bytes]:
    _, _, nocs = _meta_targets()
    return {str(p.relative_to(nocs.parent)): p.read_bytes() for p in sorted(nocs.parent.rglob("*")) if p.is_file()}


@FUZZ
@given(st.deferred(lambda: st.one_of(*(st.tuples(st.just(name), st.one_of(mutated_bytes(data), st.none()))
                                       for name, data in _nocs_files().items()))))
@example(("gts/results_test_scene_1_0000.pkl", b"\x80\x02}q\x00(X\x01\x00\x00\x00areal/tu."))  # memo 795631973: 10 s
def test_fuzz_nocs_real_folder(case):
    name, content = case
    _, _, nocs = _meta_targets()
    with replaced(nocs.parent / name, content):
        reads_or_refuses("nocs_real_folder", lambda: read_every_frame(nocs, "nocs", gt_dir=nocs.parent / "gts"))
