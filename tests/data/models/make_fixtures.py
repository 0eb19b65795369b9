"""Write one stored model of every stored kind, and what each must compute once loaded.

Run from the repository root with ``.venv/bin/python tests/data/models/make_fixtures.py``.
It writes ``<name>.hlmodel`` (blobs of :func:`handlab.models.persist.encode_model`) and
``expected.json`` next to this file. The blobs are kept as they were first written: a later
handlab must load them and compute the same numbers (tests/models/test_stored_fixtures.py).
Running it again writes only the fixtures that are missing (a new stored kind); the ones
already listed in ``expected.json`` are kept as they are.

``expected.json`` maps each fixture name to ``{"file", "kind", "calls"}``; a call is
``{"method", "args", "output"}``: ``method`` is a method of the loaded object, ``"float"``
(the number itself) or ``"[]"`` (``args`` is a path of keys into a dict), ``args`` are JSON
arrays passed as numpy arrays (numbers as they are), ``output`` is what today's code returned.
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.pipeline import make_pipeline
from sklearn.preprocessing import StandardScaler

from handlab.models.elm import ELMClassifier
from handlab.models.patterns import make_svm
from handlab.models.persist import decode_model, encode_model, read_model_header
from handlab.models.posture import PostureCompensator
from handlab.models.rbf import RBFNetworkRegressor, make_bp_network
from handlab.models.regression import NMFLRDecoder, SupervisedNMFDecoder
from handlab.models.synergy import SynergyDecoder

HERE = Path(__file__).resolve().parent
SEED = 20240611


def _data() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(SEED)
    t = np.linspace(0, 4 * np.pi, 120)
    drives = np.vstack([np.clip(np.sin(t), 0, None), np.clip(-np.sin(t), 0, None)])
    envelope = (np.array([[0.9, 0.2], [0.1, 0.8], [0.3, 0.3]]) @ drives).T
    w = np.kron(np.eye(4), [[1.0], [0.6]]) + 0.05
    act = rng.random((80, 4)) * (rng.random((80, 4)) < 0.4)
    act[:4] = np.eye(4)
    mav = act @ w.T + 0.01 * rng.random((80, 8))
    X = rng.uniform(-2, 2, size=(60, 2))
    return {"envelope": envelope, "act": act, "mav": mav, "X": X,
            "y_reg": np.sin(X[:, 0]) + 0.5 * X[:, 1] ** 2,
            "y_cls": (X[:, 0] > 0).astype(np.int64) + (X[:, 1] > 0)}


def _models(d: dict[str, np.ndarray]) -> dict[str, tuple[Any, str | None, list[dict]]]:
    """name -> (object, data_kind, calls without outputs)."""
    env, mav, act, X = d["envelope"], d["mav"], d["act"], d["X"]
    probe_x = X[:5].tolist()
    out: dict[str, tuple[Any, str | None, list[dict]]] = {}
    syn = SynergyDecoder(random_state=0, max_iter=300).fit(env)
    out["synergy-decoder"] = (syn, None, [
        {"method": "sigma_input", "args": [env[::25].tolist()]},
        {"method": "transform", "args": [env[::25].tolist()]},
        {"method": "sigma_input_one", "args": [env[30].tolist()]}])
    for name, cls in (("supervised-nmf-decoder", SupervisedNMFDecoder),
                      ("nmf-lr-decoder", NMFLRDecoder)):
        out[name] = (cls().fit(mav, act), None, [
            {"method": "predict", "args": [mav[:5].tolist()]},
            {"method": "activations", "args": [mav[:5].tolist()]},
            {"method": "predict_one", "args": [mav[7].tolist()]}])
    comp = PostureCompensator().fit(mav[:10] * 0.1, mav[10:20] * 0.2)
    out["posture-compensator"] = (comp, None, [
        {"method": "transform", "args": [mav[:4].tolist(), [0.0, 0.4, 1.2, 1.5707963267948966]]},
        {"method": "transform_one", "args": [mav[5].tolist(), 0.9]}])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        rbf = RBFNetworkRegressor(n_centers=6, max_iter=40, random_state=1).fit(X, d["y_reg"])
        mlp = make_bp_network(random_state=2, hidden_layer_sizes=(5, 3), max_iter=40)
        mlp.fit(X, d["y_reg"])
    out["rbf-network"] = (rbf, None, [{"method": "predict", "args": [probe_x]},
                                      {"method": "predict_one", "args": [X[7].tolist()]}])
    out["bp-network"] = (mlp, None, [{"method": "predict", "args": [probe_x]}])
    out["mlp-regressor"] = (mlp.named_steps["mlp"], None, [{"method": "predict",
                                                            "args": [probe_x]}])
    out["standard-scaler"] = (mlp.named_steps["scaler"], None, [{"method": "transform",
                                                                 "args": [probe_x]}])
    elm = ELMClassifier(n_hidden=8, random_state=3).fit(X, d["y_cls"])
    out["elm-classifier"] = (elm, None, [{"method": "decision_function", "args": [probe_x]},
                                         {"method": "predict", "args": [probe_x]}])
    pipe = make_pipeline(StandardScaler(), ELMClassifier(n_hidden=8, random_state=4))
    out["pipeline"] = (pipe.fit(X, d["y_cls"]), None, [
        {"method": "decision_function", "args": [probe_x]},
        {"method": "predict", "args": [probe_x]}])
    svm = make_svm(4.0, 0.5).fit(X[:40], d["y_cls"][:40])
    out["pattern-svc"] = (svm, None, [{"method": "decision_function", "args": [probe_x]},
                                      {"method": "predict", "args": [probe_x]}])
    out["float"] = (1.2345678901234567, None, [{"method": "float", "args": []}])
    cal = {"mav": mav[:12], "activations": act[:12], "forearm_angle_rad": 0.7853981633974483,
           "rest": mav[:3]}
    out["calibration-data"] = (cal, "calibration-data", [
        {"method": "[]", "args": [k]} for k in ("mav", "activations", "forearm_angle_rad",
                                                "rest")])
    rec = {"session_key": "assembly-1#1", "session_index": 1, "group": 3,
           "channels": ["e1", "e2", "e3"], "rate_hz": 100.0, "onsets_s": {1: 2.5, 7: 9.25},
           "recordings": {1: np.abs(mav[:6, :3]).astype(np.float32),
                          7: np.abs(mav[6:10, :3]).astype(np.float32)}}
    out["motion-pattern-recordings"] = (rec, "motion-pattern-recordings", [
        {"method": "[]", "args": ["recordings", 1]}, {"method": "[]", "args": ["recordings", 7]},
        {"method": "[]", "args": ["onsets_s", 7]}, {"method": "[]", "args": ["channels"]},
        {"method": "[]", "args": ["group"]}, {"method": "[]", "args": ["session_key"]}])
    return out


def call(obj: Any, method: str, args: list[Any]) -> Any:
    """What ``expected.json``'s call computes on ``obj`` (shared with the test)."""
    if method == "float":
        return float(obj)
    if method == "[]":
        value = obj
        for key in args:
            value = value[key]
        return value
    return getattr(obj, method)(*[np.asarray(a) if isinstance(a, list) else a for a in args])


def _json(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, tuple):
        return list(value)
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value


def main() -> int:
    path_expected = HERE / "expected.json"
    expected = json.loads(path_expected.read_text()) if path_expected.exists() else {}
    for name, (obj, data_kind, calls) in _models(_data()).items():
        path = HERE / f"{name}.hlmodel"
        if name in expected and path.exists():
            continue                    # written by an earlier release: kept as it is
        blob = encode_model(obj, data_kind=data_kind, name=f"fixture {name!r}")
        path.write_bytes(blob)
        loaded = decode_model(blob, name=f"fixture {name!r}")
        for c in calls:
            c["output"] = _json(call(loaded, c["method"], c["args"]))
        expected[name] = {"file": path.name, "kind": read_model_header(blob)["kind"],
                          "written_by": read_model_header(blob)["written_by"], "calls": calls}
        print(f"wrote {path.name} ({len(blob)} bytes)")
    lines = [f"{json.dumps(k)}: {json.dumps(v, sort_keys=True)}"      # one fixture a line
             for k, v in sorted(expected.items())]
    path_expected.write_text("{\n" + ",\n".join(lines) + "\n}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
