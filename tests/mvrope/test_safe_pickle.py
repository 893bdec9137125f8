"""The restricted unpickler: NOCS-format pickles load at every protocol; a pickle that would call
anything else is refused before it runs."""

import pickle
from collections import OrderedDict

import numpy as np
import pytest

from mvrope.errors import InputFileError
from mvrope.io.nocs_results import read_pickle_dict
from mvrope.io.safe_pickle import RefusedPickleError, safe_loads


def _nocs_dict():
    return {"gt_class_ids": np.array([1, 6], dtype=np.int32), "gt_RTs": np.eye(4)[None].repeat(2, 0),
            "gt_scales": np.ones((2, 3)), "gt_handle_visibility": np.array([True, False]),
            "pred_scores": np.array([0.9, 0.5], dtype=np.float32), "image_path": "scene_1/0000",
            "score": np.float64(0.25), "ids": [1, 2], "pair": (3, 4.5), "meta": OrderedDict(a=1)}


@pytest.mark.parametrize("protocol", range(pickle.HIGHEST_PROTOCOL + 1))
def test_nocs_dicts_load_unchanged_at_every_protocol(protocol):
    original = _nocs_dict()
    loaded = safe_loads(pickle.dumps(original, protocol=protocol))
    assert loaded.keys() == original.keys()
    for key, value in original.items():
        if isinstance(value, np.ndarray):
            assert loaded[key].dtype == value.dtype and np.array_equal(loaded[key], value)
        else:
            assert loaded[key] == value


class _Exploit:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (exec, (f"open({self.path!r}, 'w').close()",))


def test_a_pickle_that_would_run_code_is_refused_without_running_it(tmp_path):
    marker = tmp_path / "PWNED"
    data = pickle.dumps({"gt_class_ids": np.array([1]), "x": _Exploit(str(marker))})
    with pytest.raises(RefusedPickleError, match="builtins.exec"):
        safe_loads(data)
    assert not marker.exists()
    path = tmp_path / "0000_gt.pkl"
    path.write_bytes(data)
    with pytest.raises(InputFileError) as err:
        read_pickle_dict(path)
    assert str(path) in str(err.value) and "builtins.exec" in str(err.value) and "\n" not in str(err.value)
    assert not marker.exists()


@pytest.mark.parametrize("target", ["os.system", "subprocess.Popen", "numpy.load", "builtins.eval"])
def test_other_callables_are_refused(target):
    module, name = target.rsplit(".", 1)
    data = b"\x80\x02c" + module.encode() + b"\n" + name.encode() + b"\nq\x00."  # a bare GLOBAL opcode
    with pytest.raises(RefusedPickleError):
        safe_loads(data)
