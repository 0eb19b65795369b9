"""Stored models are data: every kind round-trips to the same predictions, and loading refuses,
without running anything, whatever it does not recognise (pickles above all)."""

from __future__ import annotations

import io
import json
import pickle
import struct
import warnings
import zipfile
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVC

from handlab.models.elm import ELMClassifier
from handlab.models.errors import ModelError
from handlab.models.patterns import make_svm
from handlab.models.persist import (FORMAT_VERSION, MAGIC, Codec, Stored, codec_kinds,
                                    decode_model, encode_model, is_pickle_blob,
                                    read_model_header, register_codec)
from handlab.models.posture import PostureCompensator
from handlab.models.rbf import RBFNetworkRegressor, make_bp_network
from handlab.models.regression import NMFLRDecoder, SupervisedNMFDecoder
from handlab.models.svm import PatternSVC
from handlab.models.synergy import SynergyDecoder

SEED = 7


# --------------------------------------------------------------------------- models


@pytest.fixture(scope="module")
def data() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(SEED)
    t = np.linspace(0, 4 * np.pi, 300)
    drives = np.vstack([np.clip(np.sin(t), 0, None), np.clip(-np.sin(t), 0, None)])
    w = np.kron(np.eye(4), [[1.0], [0.6]]) + 0.05
    act = rng.random((200, 4)) * (rng.random((200, 4)) < 0.4)
    act[:4] = np.eye(4)
    X = rng.uniform(-2, 2, size=(150, 3))
    return {"envelope": (np.array([[0.9, 0.2], [0.1, 0.8], [0.3, 0.4]]) @ drives).T,
            "act": act, "mav": act @ w.T + 0.01 * rng.random((200, 8)), "X": X,
            "y_reg": np.sin(X[:, 0]) + 0.5 * X[:, 1] ** 2 - X[:, 2],
            "y_cls": (X[:, 0] > 0).astype(int) + (X[:, 1] > 0) + 2 * (X[:, 2] > 1)}


def _quiet_fit(model: Any, X: np.ndarray, y: np.ndarray) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        return model.fit(X, y)


def _same(a: Any, b: Any) -> None:
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


#: name -> (build(data) -> (object, data_kind), check(saved, loaded, data)); every check
#: compares bit for bit.
MODELS: dict[str, tuple[Any, Any]] = {
    "synergy-decoder": (
        lambda d: (SynergyDecoder(random_state=0).fit(d["envelope"]), None),
        lambda a, b, d: (_same(a.sigma_input(d["envelope"]), b.sigma_input(d["envelope"])),
                         _same(a.transform(d["envelope"]), b.transform(d["envelope"])),
                         _same(a.sigma_input_one(d["envelope"][40]),
                               b.sigma_input_one(d["envelope"][40])),
                         _same(a.c_scale_, b.c_scale_), _same(a.n_iter_, b.n_iter_))),
    "supervised-nmf-decoder": (
        lambda d: (SupervisedNMFDecoder().fit(d["mav"], d["act"]), None),
        lambda a, b, d: (_same(a.predict(d["mav"]), b.predict(d["mav"])),
                         _same(a.activations(d["mav"]), b.activations(d["mav"])),
                         _same(a.predict_one(d["mav"][9]), b.predict_one(d["mav"][9])),
                         _same(a.score(d["mav"], d["act"]), b.score(d["mav"], d["act"])))),
    "nmf-lr-decoder": (
        lambda d: (NMFLRDecoder(alpha=1e-3).fit(d["mav"], d["act"]), None),
        lambda a, b, d: (_same(a.predict(d["mav"]), b.predict(d["mav"])),
                         _same(a.predict_one(d["mav"][9]), b.predict_one(d["mav"][9])),
                         _same(a.B_, b.B_), _same(a.alpha, b.alpha))),
    "posture-compensator": (
        lambda d: (PostureCompensator(form="printed").fit(d["mav"][:20] + 0.1,
                                                          d["mav"][20:40] + 0.2), None),
        lambda a, b, d: (_same(a.transform(d["mav"], 0.8), b.transform(d["mav"], 0.8)),
                         _same(a.transform_one(d["mav"][3], 1.2),
                               b.transform_one(d["mav"][3], 1.2)),
                         _same(a.form, b.form))),
    "rbf-network": (
        lambda d: (_quiet_fit(RBFNetworkRegressor(n_centers=8, max_iter=60, random_state=1),
                              d["X"], d["y_reg"]), None),
        lambda a, b, d: (_same(a.predict(d["X"]), b.predict(d["X"])),
                         _same(a.predict_one(d["X"][5]), b.predict_one(d["X"][5])),
                         _same(a.loss_curve_, b.loss_curve_))),
    "elm-classifier": (
        lambda d: (ELMClassifier(n_hidden=12, random_state=2).fit(d["X"], d["y_cls"]), None),
        lambda a, b, d: (_same(a.decision_function(d["X"]), b.decision_function(d["X"])),
                         _same(a.predict(d["X"]), b.predict(d["X"])))),
    "pattern-svc": (
        lambda d: (make_svm(8.0, 0.5).fit(d["X"], d["y_cls"]), None),
        lambda a, b, d: (_same(a.decision_function(d["X"]), b.decision_function(d["X"])),
                         _same(a.predict(d["X"]), b.predict(d["X"])),
                         _same(a.support_vectors_, b.support_vectors_),
                         _same(a.decision_function_shape, "ovo"))),
    "standard-scaler": (
        lambda d: (StandardScaler().fit(d["X"]), None),
        lambda a, b, d: (_same(a.transform(d["X"]), b.transform(d["X"])),
                         _same(a.inverse_transform(d["X"]), b.inverse_transform(d["X"])))),
    "mlp-regressor": (
        lambda d: (_quiet_fit(make_bp_network(random_state=3, max_iter=60), d["X"],
                              d["y_reg"]).named_steps["mlp"], None),
        lambda a, b, d: (_same(a.predict(d["X"]), b.predict(d["X"])),
                         _same(a.loss_curve_, b.loss_curve_))),
    "pipeline": (
        lambda d: (make_pipeline(StandardScaler(), ELMClassifier(n_hidden=10, random_state=4))
                   .fit(d["X"], d["y_cls"]), None),
        lambda a, b, d: (_same(a.decision_function(d["X"]), b.decision_function(d["X"])),
                         _same(list(a.named_steps), list(b.named_steps)))),
    "float": (
        lambda d: (0.1 + 0.2, None),
        lambda a, b, d: (_same(a, b), _same(type(b), float))),
    "calibration-data": (
        lambda d: ({"mav": d["mav"], "activations": d["act"], "forearm_angle_rad": 1.25,
                    "rest": d["mav"][:7]}, "calibration-data"),
        lambda a, b, d: ([_same(a[k], b[k]) for k in a], _same(list(a), list(b)))),
    "motion-pattern-recordings": (
        lambda d: ({"session_key": "assembly-1#2", "session_index": 2, "group": 4,
                    "channels": ["e1", "e2", "e3"], "rate_hz": 100.0,
                    "onsets_s": {1: 0.5, 26: 7.25},
                    "recordings": {1: d["X"][:9].astype(np.float32),
                                   26: d["X"][9:14].astype(np.float32)}},
                   "motion-pattern-recordings"),
        lambda a, b, d: (_same(list(a), list(b)), _same(a["onsets_s"], b["onsets_s"]),
                         _same(list(a["recordings"]), list(b["recordings"])),
                         [(_same(a["recordings"][p], b["recordings"][p]),
                           _same(b["recordings"][p].dtype, np.float32)) for p in a["recordings"]],
                         [_same(a[k], b[k]) for k in ("session_key", "session_index", "group",
                                                      "channels", "rate_hz")])),
}


@pytest.fixture(scope="module")
def built(data: dict[str, np.ndarray]) -> dict[str, tuple[Any, str | None, bytes]]:
    out = {}
    for name, (build, _) in MODELS.items():
        obj, data_kind = build(data)
        out[name] = (obj, data_kind, encode_model(obj, data_kind=data_kind))
    return out


@pytest.mark.parametrize("name", sorted(MODELS))
def test_what_is_loaded_predicts_exactly_what_was_saved(name, built, data):
    obj, _, blob = built[name]
    loaded = decode_model(blob)
    assert loaded is not obj
    MODELS[name][1](obj, loaded, data)
    assert read_model_header(blob)["kind"] == name


def test_every_stored_kind_has_a_round_trip():
    assert set(MODELS) == set(codec_kinds())


def test_the_bp_network_round_trips_as_a_pipeline_of_scaler_and_mlp(data):
    bp = _quiet_fit(make_bp_network(random_state=5, max_iter=60), data["X"], data["y_reg"])
    loaded = decode_model(encode_model(bp))
    _same(bp.predict(data["X"]), loaded.predict(data["X"]))
    assert [type(s).__name__ for s in loaded.named_steps.values()] == ["StandardScaler",
                                                                      "MLPRegressor"]


def test_an_rbf_network_with_early_stopping_keeps_its_validation_curve(data):
    net = _quiet_fit(RBFNetworkRegressor(n_centers=6, max_iter=30, early_stopping=True,
                                         random_state=6), data["X"], data["y_reg"])
    loaded = decode_model(encode_model(net))
    assert loaded.validation_loss_curve_ == net.validation_loss_curve_
    _same(net.predict(data["X"]), loaded.predict(data["X"]))


def test_the_same_model_gives_the_same_bytes(built):
    obj, data_kind, blob = built["pipeline"]
    assert encode_model(obj, data_kind=data_kind) == blob


def test_the_header_names_the_kind_and_the_versions_that_wrote_it(built):
    blob = built["elm-classifier"][2]
    assert blob.startswith(MAGIC)
    assert read_model_header(blob) == {
        "format": FORMAT_VERSION, "kind": "elm-classifier", "version": 1,
        "written_by": {"handlab": metadata.version("handlab"),
                       "numpy": metadata.version("numpy"),
                       "scikit-learn": metadata.version("scikit-learn")}}
    assert b"pickle" not in blob and not is_pickle_blob(blob)


# --------------------------------------------------------------------------- blob surgery


def _parts(blob: bytes) -> tuple[dict[str, Any], dict[str, bytes]]:
    """The header (parsed) and the raw ZIP members of a blob."""
    _, length = struct.unpack_from("<HI", blob, len(MAGIC))
    start = len(MAGIC) + 6
    header = json.loads(blob[start:start + length])
    with zipfile.ZipFile(io.BytesIO(blob[start + length:])) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    return header, members


def _npy(arr: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, arr, allow_pickle=True)
    return buf.getvalue()


def _blob(header: dict[str, Any], members: dict[str, bytes], fmt: int = FORMAT_VERSION) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, raw in members.items():
            zf.writestr(name, raw)
    text = json.dumps(header).encode()
    return MAGIC + struct.pack("<HI", fmt, len(text)) + text + buf.getvalue()


def _member(header: dict[str, Any], array: str) -> str:
    return header["model"]["arrays"][array] + ".npy"


@pytest.fixture
def elm_blob(built) -> bytes:
    return built["elm-classifier"][2]


class _Planted:
    """Unpickling this creates a file: proof that code from the store ran."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.write_text, (self.path, "code from the store ran"))


def test_a_pickle_is_refused_without_being_unpickled(tmp_path):
    planted = tmp_path / "ran.txt"
    blob = pickle.dumps(_Planted(planted), protocol=5)
    assert is_pickle_blob(blob)
    with pytest.raises(ModelError, match=r"^model 'decoder' was stored as a Python pickle, the "
                                         r"model format of earlier handlab releases; handlab no "
                                         r"longer loads pickles, because unpickling runs "
                                         r"whatever code the stored bytes name\. The model has "
                                         r"to be fitted again$"):
        decode_model(blob, name="model 'decoder'")
    assert not planted.exists()
    pickle.loads(blob)                     # the same bytes do run code when unpickled
    assert planted.read_text() == "code from the store ran"


def test_an_object_array_inside_the_zip_is_refused_without_running(tmp_path, elm_blob):
    planted = tmp_path / "ran.txt"
    header, members = _parts(elm_blob)
    evil = np.empty(1, dtype=object)
    evil[0] = _Planted(planted)
    members[_member(header, "biases_")] = _npy(evil)
    with pytest.raises(ModelError, match=r"^model: array member 'a\d+' cannot be loaded without "
                                         r"pickles \(.*\); refused$"):
        decode_model(_blob(header, members))
    assert not planted.exists()


@pytest.mark.parametrize("blob, match", [
    (b"GIF89a\x01\x00\x01\x00", r"^model is not a stored handlab model: it starts with "
                                r"b'GIF89a\\x01\\x00', expected b'\\x89HLMODEL'$"),
    (MAGIC + b"\x01", r"^model: the stored model is truncated \(9 bytes, its header alone "
                      r"takes 14\)$"),
    (MAGIC + struct.pack("<HI", 1, 500) + b"{}", r"^model: the stored model is truncated \(its "
                                                 r"header should take 500 bytes, 2 are left\)$"),
    (MAGIC + struct.pack("<HI", 1, 3) + b"{x}", r"^model: the stored model's header is not "
                                                r"valid JSON"),
    (MAGIC + struct.pack("<HI", 1, 2) + b"[]", r"^model: the stored model's header has list, "
                                               r"expected the keys \['format', 'model', "
                                               r"'written_by'\]$"),
    (MAGIC + struct.pack("<HI", 0, 2) + b"{}", r"^model: model format 0 does not exist; "
                                               r"expected 1 to 1$"),
    (b"", r"^model is not a stored handlab model: it starts with b'', expected"),
])
def test_what_is_not_a_model_blob_is_refused(blob, match):
    with pytest.raises(ModelError, match=match):
        decode_model(blob)


def test_a_newer_format_is_refused_naming_the_handlab_that_wrote_it(elm_blob):
    header, members = _parts(elm_blob)
    header["format"] = FORMAT_VERSION + 1
    header["written_by"]["handlab"] = "9.1.0"
    with pytest.raises(ModelError, match=rf"^model 'gesture:elm' was written in model format "
                                         rf"{FORMAT_VERSION + 1} by handlab 9\.1\.0; this handlab "
                                         rf"\(.+\) reads format {FORMAT_VERSION} and earlier: "
                                         r"upgrade handlab to load it$"):
        decode_model(_blob(header, members, fmt=FORMAT_VERSION + 1), name="model 'gesture:elm'")


def test_an_unknown_kind_is_refused(elm_blob):
    header, members = _parts(elm_blob)
    header["model"]["kind"] = "torch-module"
    with pytest.raises(ModelError, match=r"^model: unknown model kind 'torch-module'; this "
                                         r"handlab \(.+\) stores calibration-data, "
                                         r"elm-classifier, float, "):
        decode_model(_blob(header, members))


def test_a_newer_kind_version_is_refused(elm_blob):
    header, members = _parts(elm_blob)
    header["model"]["version"] = 2
    header["written_by"]["handlab"] = "0.9.0"
    with pytest.raises(ModelError, match=r"^model \(kind 'elm-classifier'\): layout version 2 "
                                         r"was written by handlab 0\.9\.0; this handlab \(.+\) "
                                         r"reads versions up to 1: upgrade handlab to load it$"):
        decode_model(_blob(header, members))


def _edit_array(blob: bytes, array: str, fn: Any) -> bytes:
    header, members = _parts(blob)
    member = _member(header, array)
    arr = np.lib.format.read_array(io.BytesIO(members[member]))
    members[member] = _npy(fn(arr))
    return _blob(header, members)


@pytest.mark.parametrize("array, fn, match", [
    ("biases_", lambda a: a[:-1], r"array 'biases_' has shape \(11,\), expected \(12,\)$"),
    ("biases_", lambda a: a[None, :], r"array 'biases_' has shape \(1, 12\), expected 1 "
                                      r"dimension\(s\) \(12,\)$"),
    ("input_weights_", lambda a: a.astype(np.int64), r"array 'input_weights_' has dtype int64, "
                                                     r"expected float64$"),
    ("output_weights_", lambda a: a[:, :2], r"array 'output_weights_' has shape \(12, 2\), "
                                            r"expected n_classes = 5 on axis 1 as in array "
                                            r"'classes_'$"),
    ("classes_", lambda a: a.astype(np.complex128), r"array 'classes_' has dtype complex128, "
                                                    r"expected int64 or int32 or float64 or str "
                                                    r"or bool$"),
])
def test_arrays_of_the_wrong_shape_or_dtype_are_refused(elm_blob, array, fn, match):
    with pytest.raises(ModelError, match=r"^model 'gesture:elm' \(kind 'elm-classifier'\): "
                                         + match):
        decode_model(_edit_array(elm_blob, array, fn), name="model 'gesture:elm'")


def test_a_missing_array_is_refused(elm_blob):
    header, members = _parts(elm_blob)
    del members[_member(header, "biases_")]
    with pytest.raises(ModelError, match=r"^model \(kind 'elm-classifier'\): array 'biases_' "
                                         r"\(ZIP member 'a\d+'\) is missing from the stored "
                                         r"arrays$"):
        decode_model(_blob(header, members))
    header, members = _parts(elm_blob)
    del members[_member(header, "biases_")]
    del header["model"]["arrays"]["biases_"]
    with pytest.raises(ModelError, match=r"^model \(kind 'elm-classifier'\): array\(s\) "
                                         r"\['biases_'\] are missing; expected \['biases_', "
                                         r"'classes_', 'input_weights_', 'output_weights_'\]$"):
        decode_model(_blob(header, members))


def test_arrays_nothing_refers_to_and_members_that_are_not_npy_are_refused(elm_blob):
    header, members = _parts(elm_blob)
    members["a99.npy"] = _npy(np.zeros(3))
    with pytest.raises(ModelError, match=r"^model: the stored arrays hold member\(s\) \['a99'\] "
                                         r"that no part of the model refers to$"):
        decode_model(_blob(header, members))
    header, members = _parts(elm_blob)
    members["notes.txt"] = b"hello"
    with pytest.raises(ModelError, match=r"^model: ZIP member 'notes.txt' is not a \.npy array$"):
        decode_model(_blob(header, members))
    blob = _blob(*_parts(elm_blob))
    with pytest.raises(ModelError, match=r"^model: the arrays of the stored model are damaged"):
        decode_model(blob[:-30])


@pytest.mark.parametrize("edit, match", [
    (lambda p: p.pop("n_hidden"), r"lacks parameter\(s\) \['n_hidden'\]; expected "
                                  r"\['alpha', 'n_features_in_', 'n_hidden', 'random_state'\]$"),
    (lambda p: p.update(activation="relu"), r"has unexpected parameter\(s\) \['activation'\]; "
                                            r"expected \["),
    (lambda p: p.update(n_hidden="12"), r"parameter 'n_hidden' is '12' \(str\), expected int$"),
    (lambda p: p.update(n_hidden=True), r"parameter 'n_hidden' is True \(bool\), expected int$"),
    (lambda p: p.update(alpha=-1.0), r"cannot be rebuilt: alpha must be a finite number >= 0, "
                                     r"got -1\.0 \(written by handlab"),
])
def test_parameters_are_checked(elm_blob, edit, match):
    header, members = _parts(elm_blob)
    edit(header["model"]["params"])
    with pytest.raises(ModelError, match=r"^model \(kind 'elm-classifier'\): " + match):
        decode_model(_blob(header, members))


def test_a_bad_value_inside_a_model_is_refused_by_its_class(built):
    header, members = _parts(built["posture-compensator"][2])
    header["model"]["params"]["form"] = "sideways"
    with pytest.raises(ModelError, match=r"^model \(kind 'posture-compensator'\): cannot be "
                                         r"rebuilt: form must be one of 'offset', 'printed', got "
                                         r"'sideways'"):
        decode_model(_blob(header, members))


def test_an_mlp_activation_outside_the_list_is_refused(built):
    header, members = _parts(built["mlp-regressor"][2])
    header["model"]["params"]["out_activation_"] = "softmax"
    with pytest.raises(ModelError, match=r"^model \(kind 'mlp-regressor'\): out_activation_ is "
                                         r"'softmax', expected one of \['identity', 'logistic', "
                                         r"'tanh', 'relu'\]$"):
        decode_model(_blob(header, members))


def test_a_pipeline_missing_a_step_is_refused(built):
    header, members = _parts(built["pipeline"][2])
    header["model"]["children"].pop("standardscaler")
    with pytest.raises(ModelError, match=r"^model \(kind 'pipeline'\): has parts "
                                         r"\['elmclassifier'\], expected \['elmclassifier', "
                                         r"'standardscaler'\]$"):
        decode_model(_blob(header, members))


def test_a_part_of_a_pipeline_is_named_in_the_message(built):
    header, members = _parts(built["pipeline"][2])
    step = header["model"]["children"]["elmclassifier"]
    members[step["arrays"]["biases_"] + ".npy"] = _npy(np.zeros(3))
    with pytest.raises(ModelError, match=r"^model, part 'elmclassifier' \(kind "
                                         r"'elm-classifier'\): array 'biases_' has shape \(3,\), "
                                         r"expected \(10,\)$"):
        decode_model(_blob(header, members))


def test_an_svm_whose_refit_differs_from_what_was_stored_is_refused(built):
    blob = _edit_array(built["pattern-svc"][2], "dual_coef_", lambda a: 2 * a)
    with pytest.raises(ModelError, match=r"^model \(kind 'pattern-svc'\): cannot be rebuilt: "
                                         r"refitting the SVM on its stored samples gave other "
                                         r"dual_coef_ \(largest difference [0-9.e+-]+\): this "
                                         r"scikit-learn fits another machine; fit the model "
                                         r"again \(written by handlab"):
        decode_model(blob)
    blob = _edit_array(built["pattern-svc"][2], "support_", lambda a: a[::-1].copy())
    with pytest.raises(ModelError, match=r"gave \d+ other support vectors than the \d+ stored"):
        decode_model(blob)


def test_a_refitted_svm_keeps_its_training_samples(built, data):
    svm = decode_model(built["pattern-svc"][2])
    assert isinstance(svm, PatternSVC) and isinstance(svm, SVC)
    _same(svm.fit_X_, data["X"])
    _same(svm.fit_y_, data["y_cls"])


# --------------------------------------------------------------------------- encoding errors


def test_a_plain_svc_cannot_be_stored(data):
    svc = SVC().fit(data["X"], data["y_cls"])
    with pytest.raises(ModelError, match=r"^model 'svm': a sklearn\.svm\._classes\.SVC cannot be "
                                         r"stored: no stored kind is registered for it; stored "
                                         r"kinds: calibration-data \(data\), elm-classifier "
                                         r"\(ELMClassifier\), .*pattern-svc \(PatternSVC\)"):
        encode_model(svc, name="model 'svm'")


def test_plain_data_needs_its_data_kind_and_its_layout(data):
    cal = {"mav": data["mav"], "activations": data["act"], "forearm_angle_rad": 0.0,
           "rest": data["mav"][:3]}
    with pytest.raises(ModelError, match=r"^model: a builtins\.dict cannot be stored as data "
                                         r"kind 'calibration': no stored kind is registered for "
                                         r"its type and 'calibration' is not a data kind; "
                                         r"stored kinds: "):
        encode_model(cal, data_kind="calibration")
    with pytest.raises(ModelError, match=r"^model \(kind 'calibration-data'\): calibration data "
                                         r"must be a dict with the keys \['mav', 'activations', "
                                         r"'forearm_angle_rad', 'rest'\], got \['mav'\]$"):
        encode_model({"mav": data["mav"]}, data_kind="calibration-data")
    bad = dict(cal, activations=data["act"][:10])
    with pytest.raises(ModelError, match=r"^model \(kind 'calibration-data'\): array "
                                         r"'activations' has shape \(10, 4\), expected n_samples "
                                         r"= 200 on axis 0 as in array 'mav'$"):
        encode_model(bad, data_kind="calibration-data")
    objects = dict(cal, rest=np.array([None, 1], dtype=object))
    with pytest.raises(ModelError, match=r"array 'rest' holds Python objects \(dtype object\)"):
        encode_model(objects, data_kind="calibration-data")


def test_a_random_state_object_is_refused_when_storing(data):
    elm = ELMClassifier(n_hidden=5, random_state=np.random.RandomState(0)).fit(data["X"],
                                                                              data["y_cls"])
    with pytest.raises(ModelError, match=r"^model: parameter random_state is a numpy\.random\."
                                         r"mtrand\.RandomState \(.*\); a stored model holds JSON "
                                         r"values only .*; pass random_state as an int or None$"):
        encode_model(elm)


def test_a_kind_is_registered_once():
    codec = Codec("float", 1, lambda o: Stored({}), lambda s, c: None, {})
    with pytest.raises(ModelError, match=r"^stored kind 'float' is already registered$"):
        register_codec(codec)
    with pytest.raises(ModelError, match=r"^stored kind 'x': version must be an integer >= 1, "
                                         r"got 0$"):
        register_codec(Codec("x", 0, lambda o: Stored({}), lambda s, c: None, {}))
