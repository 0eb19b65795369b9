"""The stored kinds of handlab: one registered codec per kind of object a session saves.

Stored kind, the object, and the trial kind that saves it:

- ``synergy-decoder``: :class:`~handlab.models.synergy.SynergyDecoder` (synergy-calibration)
- ``supervised-nmf-decoder``, ``nmf-lr-decoder``:
  :class:`~handlab.models.regression.SupervisedNMFDecoder`,
  :class:`~handlab.models.regression.NMFLRDecoder` (screen-guided-calibration)
- ``posture-compensator``: :class:`~handlab.models.posture.PostureCompensator`
  (screen-guided-calibration)
- ``rbf-network``: :class:`~handlab.models.rbf.RBFNetworkRegressor` (estimator-calibration)
- ``elm-classifier``: :class:`~handlab.models.elm.ELMClassifier` (gesture-calibration, alone or
  behind a scaler)
- ``pattern-svc``: :class:`~handlab.models.svm.PatternSVC` (motion-pattern-svm)
- ``standard-scaler``, ``mlp-regressor``: :class:`sklearn.preprocessing.StandardScaler`,
  :class:`sklearn.neural_network.MLPRegressor` (steps of the pipelines below)
- ``pipeline``: :class:`sklearn.pipeline.Pipeline` (the gesture ELM behind a scaler, the BP
  network of estimator-calibration)
- ``float``: a number, ``float`` or ``numpy.float64`` (reference-force)
- ``calibration-data`` (data): a dict ``mav``, ``activations``, ``rest`` (arrays) and
  ``forearm_angle_rad`` (screen-guided-calibration)
- ``motion-pattern-recordings`` (data): a dict of one recording per pattern of a group, with
  ``session_key``, ``session_index``, ``group``, ``channels``, ``rate_hz`` and ``onsets_s``
  (motion-pattern-calibration)

handlab's own estimators store what their ``to_state`` gives and come back through their
``from_state`` (constructor parameters and fitted scalars in JSON, fitted arrays by attribute
name), so each class owns the list of its fitted attributes and rebuilds its own per-tick
caches.

scikit-learn estimators
-----------------------
The representation chosen for each is the one that survives scikit-learn releases:

- ``StandardScaler`` and ``MLPRegressor``: the fitted arrays, rebuilt explicitly through the
  documented public attributes their ``transform``/``predict`` read (``mean_``, ``scale_``,
  ``var_``; ``coefs_``, ``intercepts_``, ``n_layers_``, ``out_activation_``). These have kept
  their names and meaning for many releases.
- ``SVC``: its fitted machine lives in private attributes laid out for libsvm, so rebuilding it
  from arrays would depend on scikit-learn internals. The pattern SVM is a
  :class:`~handlab.models.svm.PatternSVC`, which keeps its training samples; it is stored as
  hyper-parameters plus training samples and fitted again on load, deterministically, and the
  refit is checked against the stored support vectors, dual coefficients and intercepts.
- ``Pipeline``: its step names, with each step stored as its own node.

Hyper-parameters of scikit-learn classes are stored as ``get_params()`` (``hyper``); on load
only those the installed class takes are passed (tuples restored from JSON lists); any other
(one that another scikit-learn release added or dropped) is logged and left out. What a fitted
scaler or MLP computes depends on its arrays and on parameters every release has
(``with_mean``, ``with_std``, ``activation``), and a refitted SVM is checked.

Not skops: it would add a dependency, its loader rebuilds an estimator's ``__dict__``
(scikit-learn's private layout, so it breaks across releases in the same way as a pickle), and
its list of trusted types has to be kept by hand. The layouts here need only numpy and json,
and each is written out, and versioned, in this module.
"""

from __future__ import annotations

import importlib
import inspect
import logging
from typing import Any

import numpy as np

from .errors import ModelError
from .persist import ArraySpec, Codec, DecodeContext, Stored, register_codec

__all__: list[str] = []

logger = logging.getLogger(__name__)

_I, _F, _S, _B, _L, _D = ("int",), ("float",), ("str",), ("bool",), ("list",), ("dict",)
_OPT_I, _OPT_F = ("int", "null"), ("float", "null")
#: dtypes of class labels and pattern numbers.
_LABELS = ("int64", "int32", "float64", "str", "bool")
_FLOATS = ("float64", "float32")
#: Activation functions of scikit-learn's MLP that a stored network may name.
_MLP_ACTIVATIONS = ("identity", "logistic", "tanh", "relu")


def _hyper(cls: type, stored: dict[str, Any], kind: str) -> dict[str, Any]:
    """The stored ``get_params()`` the installed ``cls`` takes, tuples restored."""
    known = set(inspect.signature(cls.__init__).parameters) - {"self"}
    left_out = sorted(set(stored) - set(known))
    if left_out:
        logger.info("%s: this %s takes no parameter(s) %s; left out", kind, cls.__name__,
                    left_out)
    return {k: tuple(v) if isinstance(v, list) else v for k, v in stored.items() if k in known}


def _own(kind: str, type_path: str, params: dict[str, tuple[str, ...]], arrays: Any) -> Codec:
    """The codec of a handlab class with ``to_state``/``from_state``."""
    module, _, qualname = type_path.partition(":")

    def encode(obj: Any) -> Stored:
        p, a = obj.to_state()
        return Stored(p, a)

    def decode(stored: Stored, context: DecodeContext) -> Any:
        cls = getattr(importlib.import_module(module), qualname)
        return cls.from_state(stored.params, stored.arrays)

    return Codec(kind, 1, encode, decode, params, arrays, types=(type_path,))


# --------------------------------------------------------------------------- handlab models

register_codec(_own(
    "synergy-decoder", "handlab.models.synergy:SynergyDecoder",
    {"n_synergies": _I, "sigma_range": _L, "flexor_channel": _I, "extensor_channel": _I,
     "closing": _S, "max_iter": _I, "tol": _F, "random_state": _OPT_I, "n_features_in_": _I,
     "extensor_index_": _I, "flexor_index_": _I, "c_scale_": _F, "c_offset_": _F,
     "sigma_bias_": _F, "reconstruction_err_": _F, "n_iter_": _I},
    lambda p: {"synergies_": ArraySpec((p["n_features_in_"], p["n_synergies"])),
               "pinv_": ArraySpec((p["n_synergies"], p["n_features_in_"])),
               "sigma_weights_": ArraySpec((p["n_features_in_"],))}))


def _activation_arrays(p: dict[str, Any], *, with_lr: bool) -> dict[str, ArraySpec]:
    m, f = p["n_movements"], p["n_features_in_"]
    out = {"S_": ArraySpec((m, f)), "control_weights_": ArraySpec((m // 2, f))}
    if with_lr:
        out.update(B_=ArraySpec((m, m)), W_=ArraySpec((m, f)))
    return out


register_codec(_own(
    "supervised-nmf-decoder", "handlab.models.regression:SupervisedNMFDecoder",
    {"n_movements": _I, "n_features_in_": _I, "activation_rmse_": _F},
    lambda p: _activation_arrays(p, with_lr=False)))

register_codec(_own(
    "nmf-lr-decoder", "handlab.models.regression:NMFLRDecoder",
    {"n_movements": _I, "alpha": _F, "n_features_in_": _I, "activation_rmse_": _F},
    lambda p: _activation_arrays(p, with_lr=True)))

register_codec(_own(
    "posture-compensator", "handlab.models.posture:PostureCompensator",
    {"form": _S},
    {"mu_vertical_": ArraySpec(("n_channels",)), "mu_horizontal_": ArraySpec(("n_channels",))}))

register_codec(_own(
    "rbf-network", "handlab.models.rbf:RBFNetworkRegressor",
    {"n_centers": _I, "max_iter": _I, "learning_rate": _F, "tol": _F, "n_iter_no_change": _I,
     "batch_size": _OPT_I, "early_stopping": _B, "validation_fraction": _F,
     "random_state": _OPT_I, "n_features_in_": _I, "n_centers_": _I, "y_mean_": _F,
     "y_scale_": _F, "intercept_": _F, "best_loss_": _F, "n_iter_": _I},
    lambda p: {"mean_": ArraySpec((p["n_features_in_"],)),
               "scale_": ArraySpec((p["n_features_in_"],)),
               "centers_": ArraySpec((p["n_centers_"], p["n_features_in_"])),
               "widths_": ArraySpec((p["n_centers_"],)),
               "weights_": ArraySpec((p["n_centers_"],)),
               "loss_curve_": ArraySpec((p["n_iter_"],)),
               "validation_loss_curve_": ArraySpec((p["n_iter_"],), optional=True)}))

register_codec(_own(
    "elm-classifier", "handlab.models.elm:ELMClassifier",
    {"n_hidden": _I, "alpha": _F, "random_state": _OPT_I, "n_features_in_": _I},
    lambda p: {"classes_": ArraySpec(("n_classes",), _LABELS),
               "input_weights_": ArraySpec((p["n_features_in_"], p["n_hidden"])),
               "biases_": ArraySpec((p["n_hidden"],)),
               "output_weights_": ArraySpec((p["n_hidden"], "n_classes"))}))

register_codec(_own(
    "pattern-svc", "handlab.models.svm:PatternSVC",
    {"hyper": _D},
    {"fit_X_": ArraySpec(("n_samples", "n_features")),
     "fit_y_": ArraySpec(("n_samples",), _LABELS),
     "fit_sample_weight_": ArraySpec(("n_samples",), optional=True),
     "classes_": ArraySpec(("n_classes",), _LABELS),
     "support_": ArraySpec(("n_support",), ("int32", "int64")),
     "dual_coef_": ArraySpec((None, "n_support")),
     "intercept_": ArraySpec((None,))}))


# --------------------------------------------------------------------------- scikit-learn


def _encode_scaler(obj: Any) -> Stored:
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(obj)
    seen = obj.n_samples_seen_
    per_feature = isinstance(seen, np.ndarray) and seen.ndim == 1
    params = {"hyper": obj.get_params(), "n_features_in_": obj.n_features_in_,
              "n_samples_seen_": None if per_feature else int(seen)}
    arrays = {"mean_": obj.mean_, "var_": obj.var_, "scale_": obj.scale_,
              "n_samples_seen_": np.asarray(seen, dtype=np.int64) if per_feature else None}
    return Stored(params, arrays)


def _decode_scaler(stored: Stored, context: DecodeContext) -> Any:
    from sklearn.preprocessing import StandardScaler

    p, a = stored.params, stored.arrays
    scaler = StandardScaler(**_hyper(StandardScaler, p["hyper"], context.kind))
    if scaler.with_std and "scale_" not in a:
        raise context.error("with_std is true but the array 'scale_' is missing")
    if scaler.with_mean and "mean_" not in a:
        raise context.error("with_mean is true but the array 'mean_' is missing")
    scaler.n_features_in_ = int(p["n_features_in_"])
    scaler.n_samples_seen_ = (a["n_samples_seen_"] if p["n_samples_seen_"] is None
                              else int(p["n_samples_seen_"]))
    for key in ("mean_", "var_", "scale_"):
        setattr(scaler, key, a.get(key))
    return scaler


register_codec(Codec(
    "standard-scaler", 1, _encode_scaler, _decode_scaler,
    {"hyper": _D, "n_features_in_": _I, "n_samples_seen_": _OPT_I},
    lambda p: {k: ArraySpec((p["n_features_in_"],), optional=True)
               for k in ("mean_", "var_", "scale_")}
    | {"n_samples_seen_": ArraySpec((p["n_features_in_"],), ("int64",), optional=True)},
    types=("sklearn.preprocessing:StandardScaler",)))


def _mlp_layers(p: dict[str, Any]) -> int:
    """Weight matrices of a stored MLP (bounded, so a damaged count cannot loop for long)."""
    n = p["n_layers_"]
    return max(0, min(int(n), 1000) - 1)


def _mlp_arrays(p: dict[str, Any]) -> dict[str, ArraySpec]:
    n = _mlp_layers(p)
    out: dict[str, ArraySpec] = {}
    for i in range(n):
        rows = p["n_features_in_"] if i == 0 else f"h{i}"
        cols = p["n_outputs_"] if i == n - 1 else f"h{i + 1}"
        out[f"coefs_{i}"] = ArraySpec((rows, cols))
        out[f"intercepts_{i}"] = ArraySpec((cols,))
    out["loss_curve_"] = ArraySpec((None,), optional=True)
    out["validation_scores_"] = ArraySpec((None,), optional=True)
    return out


def _encode_mlp(obj: Any) -> Stored:
    from sklearn.utils.validation import check_is_fitted

    check_is_fitted(obj)
    params = {"hyper": obj.get_params()}
    for key in ("n_features_in_", "n_layers_", "n_outputs_", "out_activation_", "n_iter_",
                "t_", "loss_"):
        params[key] = getattr(obj, key)
    for key in ("best_loss_", "best_validation_score_"):
        params[key] = getattr(obj, key, None)
    arrays: dict[str, Any] = {}
    for i, (w, b) in enumerate(zip(obj.coefs_, obj.intercepts_)):
        arrays[f"coefs_{i}"], arrays[f"intercepts_{i}"] = w, b
    for key in ("loss_curve_", "validation_scores_"):
        value = getattr(obj, key, None)
        arrays[key] = None if value is None else np.asarray(value, dtype=np.float64)
    return Stored(params, arrays)


def _decode_mlp(stored: Stored, context: DecodeContext) -> Any:
    from sklearn.neural_network import MLPRegressor

    p, a = stored.params, stored.arrays
    mlp = MLPRegressor(**_hyper(MLPRegressor, p["hyper"], context.kind))
    for key, value in (("activation", mlp.activation), ("out_activation_", p["out_activation_"])):
        if value not in _MLP_ACTIVATIONS:
            raise context.error(f"{key} is {value!r}, expected one of {list(_MLP_ACTIVATIONS)}")
    n = _mlp_layers(p)
    if n < 1:
        raise context.error(f"n_layers_ is {p['n_layers_']!r}, expected an integer >= 2 "
                            "(input and output layers)")
    mlp.coefs_ = [a[f"coefs_{i}"] for i in range(n)]
    mlp.intercepts_ = [a[f"intercepts_{i}"] for i in range(n)]
    for key in ("n_features_in_", "n_layers_", "n_outputs_", "n_iter_", "t_"):
        setattr(mlp, key, int(p[key]))
    mlp.out_activation_ = p["out_activation_"]
    mlp.loss_ = float(p["loss_"])
    for key in ("best_loss_", "best_validation_score_"):
        setattr(mlp, key, None if p[key] is None else float(p[key]))
    for key in ("loss_curve_", "validation_scores_"):
        setattr(mlp, key, a[key].tolist() if key in a else None)
    return mlp


register_codec(Codec(
    "mlp-regressor", 1, _encode_mlp, _decode_mlp,
    {"hyper": _D, "n_features_in_": _I, "n_layers_": _I, "n_outputs_": _I,
     "out_activation_": _S, "n_iter_": _I, "t_": _I, "loss_": _F, "best_loss_": _OPT_F,
     "best_validation_score_": _OPT_F},
    _mlp_arrays, types=("sklearn.neural_network:MLPRegressor",)))


def _encode_pipeline(obj: Any) -> Stored:
    hyper = obj.get_params(deep=False)
    steps = hyper.pop("steps")
    if hyper.get("memory") is not None:
        raise ModelError(f"a pipeline with memory={hyper['memory']!r} (a cache of fitted "
                         "steps) cannot be stored; store one with memory=None")
    names = [str(n) for n, _ in steps]
    return Stored({"hyper": hyper, "steps": names}, {}, {n: est for n, est in steps})


def _decode_pipeline(stored: Stored, context: DecodeContext) -> Any:
    from sklearn.pipeline import Pipeline

    hyper = _hyper(Pipeline, stored.params["hyper"], context.kind)
    if hyper.get("memory") is not None:
        raise context.error(f"memory is {hyper['memory']!r}, expected None")
    hyper.pop("steps", None)
    names = stored.params["steps"]
    return Pipeline([(n, stored.children[n]) for n in names], **hyper)


def _step_names(p: dict[str, Any]) -> tuple[str, ...]:
    names = [s if isinstance(s, str) else repr(s) for s in p["steps"]]
    return tuple(names) if len(set(names)) == len(names) else tuple(names) + ("(repeated)",)


register_codec(Codec(
    "pipeline", 1, _encode_pipeline, _decode_pipeline, {"hyper": _D, "steps": _L}, {},
    types=("sklearn.pipeline:Pipeline",), children=_step_names))


# --------------------------------------------------------------------------- plain data

register_codec(Codec(
    "float", 1, lambda obj: Stored({"value": float(obj)}),
    lambda stored, context: float(stored.params["value"]), {"value": _F},
    types=("builtins:float", "numpy:float64")))


def _check_keys(obj: Any, keys: tuple[str, ...], what: str) -> None:
    if not isinstance(obj, dict) or set(obj) != set(keys):
        found = sorted(obj) if isinstance(obj, dict) else type(obj).__name__
        raise ModelError(f"{what} must be a dict with the keys {list(keys)}, got {found}")


_CALIBRATION_KEYS = ("mav", "activations", "forearm_angle_rad", "rest")


def _encode_calibration(obj: Any) -> Stored:
    _check_keys(obj, _CALIBRATION_KEYS, "calibration data")
    return Stored({"forearm_angle_rad": obj["forearm_angle_rad"]},
                  {k: obj[k] for k in ("mav", "activations", "rest")})


def _decode_calibration(stored: Stored, context: DecodeContext) -> dict[str, Any]:
    a = stored.arrays
    return {"mav": a["mav"], "activations": a["activations"],
            "forearm_angle_rad": float(stored.params["forearm_angle_rad"]), "rest": a["rest"]}


register_codec(Codec(
    "calibration-data", 1, _encode_calibration, _decode_calibration,
    {"forearm_angle_rad": _F},
    {"mav": ArraySpec(("n_samples", "n_channels"), _FLOATS),
     "activations": ArraySpec(("n_samples", "n_movements"), _FLOATS),
     "rest": ArraySpec(("n_rest", "n_channels"), _FLOATS)}))


_RECORDING_KEYS = ("session_key", "session_index", "group", "channels", "rate_hz", "onsets_s",
                   "recordings")


def _encode_recordings(obj: Any) -> Stored:
    _check_keys(obj, _RECORDING_KEYS, "motion-pattern recordings")
    recordings, onsets = obj["recordings"], obj["onsets_s"]
    for what, mapping in (("recordings", recordings), ("onsets_s", onsets)):
        if not isinstance(mapping, dict) or not all(
                isinstance(k, (int, np.integer)) and not isinstance(k, bool) for k in mapping):
            raise ModelError(f"motion-pattern recordings: {what} must map pattern numbers "
                             f"(int) to values, got keys {list(mapping)[:5]!r}")
    params = {k: obj[k] for k in ("session_key", "session_index", "group", "channels",
                                  "rate_hz")}
    params["patterns"] = [int(p) for p in recordings]
    params["onsets_s"] = [[int(p), float(t)] for p, t in onsets.items()]
    return Stored(params, {f"recording_{int(p)}": x for p, x in recordings.items()})


def _decode_recordings(stored: Stored, context: DecodeContext) -> dict[str, Any]:
    p = stored.params
    patterns, onsets, channels = p["patterns"], p["onsets_s"], p["channels"]
    if not all(isinstance(c, str) for c in channels):
        raise context.error(f"channels must be a list of names, got {channels!r}")
    if not all(isinstance(n, int) and not isinstance(n, bool) for n in patterns):
        raise context.error(f"patterns must be a list of pattern numbers, got {patterns!r}")
    if not all(isinstance(o, list) and len(o) == 2 and isinstance(o[0], int)
               and not isinstance(o[0], bool) and isinstance(o[1], (int, float))
               and not isinstance(o[1], bool) for o in onsets):
        raise context.error(f"onsets_s must be a list of [pattern, time_s] pairs, got {onsets!r}")
    return {"session_key": p["session_key"], "session_index": p["session_index"],
            "group": p["group"], "channels": list(channels), "rate_hz": float(p["rate_hz"]),
            "onsets_s": {n: float(t) for n, t in onsets},
            "recordings": {n: stored.arrays[f"recording_{n}"] for n in patterns}}


register_codec(Codec(
    "motion-pattern-recordings", 1, _encode_recordings, _decode_recordings,
    {"session_key": _S, "session_index": _I, "group": _I, "channels": _L, "rate_hz": _F,
     "patterns": _L, "onsets_s": _L},
    lambda p: {f"recording_{n}": ArraySpec((None, len(p["channels"])), _FLOATS)
               for n in p["patterns"]}))
