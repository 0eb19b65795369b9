"""Load and validate protocol files (and any TOML model) with clear errors."""

from __future__ import annotations

import hashlib
import tomllib
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from .errors import ProtocolError, did_you_mean, format_key_path
from .schema import (ESF_CONDITIONS, TRIAL_KINDS, AssistGraspTrial, EsfGraspTrial,
                     EstimatorCalibrationTrial, GestureCalibrationTrial, GestureTrial,
                     GraspEstimateTrial, HoldPostureTrial, Protocol, ReachTargetTrial,
                     ReferenceForceTrial, ScreenGuidedCalibrationTrial, TrackForceLevelsTrial)

__all__ = ["LoadedProtocol", "read_toml", "validate_model", "load_protocol", "parse_protocol"]

M = TypeVar("M", bound=BaseModel)


@dataclass(frozen=True)
class LoadedProtocol:
    """A validated protocol together with the exact text it came from."""

    model: Protocol
    text: str
    sha256: str
    path: str


def read_toml(path: str | Path) -> tuple[dict[str, Any], str]:
    """Read a TOML file; return the parsed table and the text.

    Raises
    ------
    ProtocolError
        If the file is missing, empty, not UTF-8 or not TOML.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ProtocolError("file not found", path) from None
    except OSError as exc:
        raise ProtocolError(f"cannot read the file ({exc.strerror})", path) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ProtocolError(f"not UTF-8 text (byte {exc.start}); expected a TOML file", path) from None
    if not text.strip():
        raise ProtocolError("the file is empty; expected a TOML protocol or session script", path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolError(f"not valid TOML: {exc}", path) from None
    return data, text


def _walk(model: type[BaseModel], loc: tuple[str | int, ...]) -> tuple[tuple[str | int, ...], Any]:
    """Follow an error location through the schema.

    Returns the location as the user wrote it (without the union-member tags pydantic inserts,
    e.g. ``track-force-levels`` in ``blocks[0].trials[0].track-force-levels.levels_n``) and the
    type found at its end (None if the location leaves the schema).
    """
    shown: list[str | int] = []
    current: Any = model
    for part in loc:
        current = _strip_optional(current)
        origin = typing.get_origin(current)
        if isinstance(current, type) and issubclass(current, BaseModel):
            field = current.model_fields.get(str(part))
            current = field.annotation if field is not None else None
        elif origin in (list, tuple):
            current = typing.get_args(current)[0] if typing.get_args(current) else None
        elif origin is dict:
            current = typing.get_args(current)[1] if typing.get_args(current) else None
        elif origin in (typing.Union, types.UnionType):
            members = [m for m in typing.get_args(current) if part in _tags_of(m)]
            if members:
                current = members[0]
                continue                      # the tag is not part of what the user wrote
            current = None
        else:
            current = None
        shown.append(part)
    return tuple(shown), current


def _strip_optional(tp: Any) -> Any:
    """Strip Annotated and ``X | None`` (a union of models is kept)."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) == 1:
                tp = args[0]
            else:
                return tp
        else:
            return tp


def _fields_at(model: type[BaseModel], loc: tuple[str | int, ...]) -> list[str]:
    """Names of the fields valid at ``loc`` (for 'did you mean' suggestions)."""
    current = _strip_optional(_walk(model, loc)[1])
    if isinstance(current, type) and issubclass(current, BaseModel):
        return list(current.model_fields)
    return []


def _tags_of(model: Any) -> tuple[str, ...]:
    """The discriminator values (``kind`` or ``driver``) a union member accepts."""
    fields = getattr(model, "model_fields", {})
    for name in ("kind", "driver"):
        if name in fields:
            return tuple(str(a) for a in typing.get_args(fields[name].annotation))
    return ()


def _describe(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _message(model: type[BaseModel], err: dict[str, Any]) -> str:
    loc = tuple(err["loc"])
    etype = err["type"]
    key = format_key_path(loc)
    # drop the union-member tag pydantic inserts in the location (e.g. 'track-force-levels')
    shown = format_key_path(_walk(model, loc)[0])
    if etype == "extra_forbidden":
        parent = loc[:-1]
        valid = _fields_at(model, parent)
        hint = did_you_mean(str(loc[-1]), valid)
        listing = f" Valid keys here: {', '.join(valid)}." if valid else ""
        return f"{shown}: unknown key '{loc[-1]}'.{hint}{listing}"
    if etype == "missing":
        return f"{shown}: required key is missing"
    if etype in ("union_tag_invalid", "union_tag_not_found"):
        ctx = err.get("ctx", {})
        tag = ctx.get("tag", err.get("input"))
        expected = ctx.get("expected_tags", "")
        field = str(ctx.get("discriminator", "'kind'")).strip("'")
        if etype == "union_tag_not_found":
            return f"{key}: missing '{field}'; expected one of {expected}"
        what = "trial kind" if "trials" in loc else field
        choices = TRIAL_KINDS if what == "trial kind" else [t.strip(" '") for t in expected.split(",")]
        return (
            f"{key}.{field}: unknown {what} {tag!r}; expected one of {expected}."
            f"{did_you_mean(str(tag), choices)}"
        )
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, "):]
    for word in ("greater than", "less than"):
        msg = msg.replace(f"Input should be {word}", f"expected a value {word}")
    msg = msg.replace("Input should be ", "expected ")
    return f"{shown}: {msg}; got {_describe(err.get('input'))}"


def validate_model(model: type[M], data: dict[str, Any], path: str | Path) -> M:
    """Validate ``data`` against ``model``; translate errors to :class:`ProtocolError`."""
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        lines = [_message(model, e) for e in errors]
        head = lines[0] if len(lines) == 1 else f"{len(lines)} problems:\n  " + "\n  ".join(lines)
        raise ProtocolError(head, path) from None


def _need_role(p: Protocol, key: str, role: str, kind: str, path: str | Path) -> None:
    """``key`` names ``role``: it must be declared under [roles] and be a ``kind`` role."""
    roles = p.roles
    if role not in roles:
        raise ProtocolError(
            f"{key}: role '{role}' is not declared under [roles]; declared roles: "
            f"{', '.join(roles)}.{did_you_mean(role, roles)}", path)
    if roles[role].kind != kind:
        raise ProtocolError(
            f"{key}: role '{role}' is a '{roles[role].kind}' role; expected a '{kind}' role", path)


def _cross_check(p: Protocol, path: str | Path) -> None:
    roles = p.roles

    def need_role(key: str, role: str, kind: str) -> None:
        _need_role(p, key, role, kind, path)

    for name in p.signal:
        if name not in roles:
            raise ProtocolError(
                f"signal.{name}: no role '{name}' under [roles]; declared roles: "
                f"{', '.join(roles)}.{did_you_mean(name, roles)}", path)
    if p.decoder is not None:
        need_role("decoder.input", p.decoder.input, "emg")
        n = roles[p.decoder.input].channels
        for attr in ("flexor_channel", "extensor_channel"):
            if getattr(p.decoder, attr) >= n:
                raise ProtocolError(
                    f"decoder.{attr}: channel {getattr(p.decoder, attr)} does not exist; role "
                    f"'{p.decoder.input}' has {n} channels (0..{n - 1})", path)
    if p.controller is not None:
        need_role("controller.output", p.controller.output, "hand")
    if p.feedback is not None:
        need_role("feedback.actuator", p.feedback.actuator, "vibrotactile")
        if p.feedback.display is not None:
            need_role("feedback.display", p.feedback.display, "display")
    for name, dec in p.decoders.items():
        need_role(f"decoders.{name}.input", dec.input, "emg")
    if p.compensation is not None:
        need_role("compensation.imu", p.compensation.imu, "imu")
    if p.estimator is not None:
        need_role("estimator.input", p.estimator.input, "emg")
    if p.assist is not None:
        need_role("assist.output", p.assist.output, "glove")
    _check_gesture(p, path)
    _check_esf(p, path)
    ids = [b.id for b in p.blocks]
    for i, b in enumerate(p.blocks):
        if ids.count(b.id) > 1:
            raise ProtocolError(f"blocks[{i}].id: block id '{b.id}' is used twice", path)
        if "object" in b.factors:
            for j, obj in enumerate(b.factors["object"]):
                if str(obj) not in p.objects:
                    raise ProtocolError(
                        f"blocks[{i}].factors.object[{j}]: unknown object {obj!r}; objects declared "
                        f"under [objects]: {', '.join(p.objects) or 'none'}."
                        f"{did_you_mean(str(obj), p.objects)}", path)
        for j, dec in enumerate(b.factors.get("decoder", [])):
            if str(dec) not in p.decoders:
                raise ProtocolError(
                    f"blocks[{i}].factors.decoder[{j}]: unknown decoder {dec!r}; decoders "
                    f"declared under [decoders]: {', '.join(p.decoders) or 'none'}."
                    f"{did_you_mean(str(dec), p.decoders)}", path)
        for j, comp in enumerate(b.factors.get("compensation", [])):
            if comp not in ("on", "off"):
                raise ProtocolError(f"blocks[{i}].factors.compensation[{j}]: {comp!r} is not "
                                    "'on' or 'off'", path)
            if comp == "on" and p.compensation is None:
                raise ProtocolError(f"blocks[{i}].factors.compensation[{j}]: compensation 'on' "
                                    "needs a [compensation] section", path)
        for j, t in enumerate(b.trials):
            key = f"blocks[{i}].trials[{j}]"
            if isinstance(t, (ReachTargetTrial, HoldPostureTrial)):
                _check_named(key, t.kind, "decoder", t.decoder, b.factors, p.decoders, path)
                if t.compensation == "on" and p.compensation is None:
                    raise ProtocolError(f"{key}.compensation: 'on' needs a [compensation] "
                                        "section", path)
            if isinstance(t, ReachTargetTrial) and t.distance is None \
                    and "distance" not in b.factors:
                raise ProtocolError(f"{key}.distance: a reach-target trial needs a distance, "
                                    "as its 'distance' key or as a block factor", path)
            if isinstance(t, (EstimatorCalibrationTrial, GraspEstimateTrial,
                              ReferenceForceTrial, AssistGraspTrial)):
                _check_named(key, t.kind, "object", t.object, b.factors, p.objects, path)
                if p.estimator is None:
                    raise ProtocolError(f"{key}: a {t.kind} trial needs an [estimator] section",
                                        path)
                if isinstance(t, AssistGraspTrial) and p.assist is None:
                    raise ProtocolError(f"{key}: an aan-grasp trial needs an [assist] section",
                                        path)
                if isinstance(t, EstimatorCalibrationTrial):
                    rate = next((r.fsr_rate_hz for r in roles.values() if r.kind == "glove"),
                                None)
                    if rate is not None and t.n_train + t.n_holdout > t.duration_s * rate:
                        raise ProtocolError(
                            f"{key}.n_train: {t.n_train} + n_holdout {t.n_holdout} pairs need "
                            f"{(t.n_train + t.n_holdout) / rate:g} s at the FSR rate of "
                            f"{rate:g} Hz; duration_s is {t.duration_s:g}", path)
            if isinstance(t, ScreenGuidedCalibrationTrial) and not p.decoders:
                raise ProtocolError(f"{key}: a screen-guided-calibration trial needs decoders "
                                    "under [decoders] to fit", path)
            if t.kind in ("motion-pattern-calibration", "motion-pattern-svm"):
                for need in ("emg", "display"):
                    if not any(r.kind == need for r in roles.values()):
                        raise ProtocolError(f"{key}: a {t.kind} trial needs a '{need}' role "
                                            "under [roles]", path)
                if t.kind == "motion-pattern-calibration" and t.group is None \
                        and "group" not in b.factors:
                    raise ProtocolError(f"{key}.group: a motion-pattern-calibration trial needs "
                                        "a group, either as its 'group' key or as a block "
                                        "factor 'group'", path)
                if t.kind == "motion-pattern-svm" and "group" not in b.factors:
                    recorded = {u.group for u in b.trials
                                if u.kind == "motion-pattern-calibration"}
                    missing = [g for g in [*t.train_groups, t.proof_group] if g not in recorded]
                    if missing:
                        raise ProtocolError(
                            f"{key}: group(s) {missing} of train_groups {t.train_groups} / "
                            f"proof_group {t.proof_group} are not recorded by a "
                            f"motion-pattern-calibration trial of block '{b.id}' (it records "
                            f"{sorted(g for g in recorded if g is not None)})", path)
            if isinstance(t, TrackForceLevelsTrial):
                _check_named(key, t.kind, "object", t.object, b.factors, p.objects, path)
                for part in ("decoder", "controller", "feedback"):
                    if getattr(p, part) is None:
                        raise ProtocolError(
                            f"{key}: a track-force-levels trial needs a [{part}] section", path)
                hand = roles[p.controller.output]
                if t.finger not in hand.force_sensors:
                    raise ProtocolError(
                        f"{key}.finger: '{t.finger}' has no force sensor on role "
                        f"'{p.controller.output}'; force_sensors = {hand.force_sensors}", path)


def _check_named(key: str, kind: str, field: str, value: str | None, factors: dict,
                 declared: dict, path: str | Path) -> None:
    """A trial's ``field`` (e.g. object, decoder) comes from its own key or a block factor,
    and a key names something declared in the protocol."""
    if value is None and field not in factors:
        article = "an" if field[0] in "aeiou" else "a"
        raise ProtocolError(
            f"{key}.{field}: a {kind} trial needs {article} {field}, either as its '{field}' key or as "
            f"a block factor '{field}'", path)
    if value is not None and value not in declared:
        raise ProtocolError(
            f"{key}.{field}: unknown {field} {value!r}; declared: "
            f"{', '.join(declared) or 'none'}.{did_you_mean(value, declared)}", path)




def _check_gesture(p: Protocol, path: str | Path) -> None:
    """The [gesture] section names a smart-glove input and a gripper output; gesture trials
    need it and name a declared gesture (by key or block factor)."""
    g = p.gesture
    if g is not None:
        for key, role, kind in (("gesture.input", g.input, "smart-glove"),
                                ("gesture.output", g.output, "gripper")):
            if role is not None:
                _need_role(p, key, role, kind, path)
    for i, b in enumerate(p.blocks):
        for j, t in enumerate(b.trials):
            key = f"blocks[{i}].trials[{j}]"
            if not isinstance(t, (GestureCalibrationTrial, GestureTrial)):
                continue
            if g is None:
                raise ProtocolError(f"{key}: a {t.kind} trial needs a [gesture] section", path)
            if isinstance(t, GestureTrial):
                _check_named(key, t.kind, "gesture", t.gesture, b.factors,
                             dict.fromkeys(g.gestures), path)
                for k, level in enumerate(b.factors.get("gesture", [])):
                    if str(level) not in g.gestures:
                        raise ProtocolError(
                            f"blocks[{i}].factors.gesture[{k}]: unknown gesture {level!r}; "
                            f"gestures declared under [gesture]: {', '.join(g.gestures)}."
                            f"{did_you_mean(str(level), g.gestures)}", path)
                if t.handover and g.output is None:
                    raise ProtocolError(f"{key}.handover: a hand-over needs a gripper "
                                        "(gesture.output)", path)



_ESF_OBJECT_KEYS = ("grasp_type", "target_grade", "weight_g", "friction")


def _check_esf(p: Protocol, path: str | Path) -> None:
    """The [esf] section names roles of the right kinds; an esf-grasp trial needs it, an
    object (key or block factor) with a grasp type, target grade, weight and friction, and a
    condition NESF, WESF or WVM (key or block factor)."""
    e = p.esf
    if e is not None:
        if e.display is None:
            raise ProtocolError("esf.display: no display role given; the ESF grasp trial cues "
                                "the subject (preshape, close, lift, release) and shows the "
                                "condition on a display, so [esf] needs display = \"<role>\" "
                                "naming a role of kind 'display'", path)
        for key, role, kind in (("esf.hand", e.hand, "prosthetic-hand"),
                                ("esf.stimulator", e.stimulator, "stimulator"),
                                ("esf.vibration", e.vibration, "vibration-motors"),
                                ("esf.emg", e.emg, "emg"), ("esf.display", e.display, "display")):
            if role is not None:
                _need_role(p, key, role, kind, path)
        n = p.roles[e.emg].channels
        if e.flexor_channel >= n:
            raise ProtocolError(f"esf.flexor_channel: channel {e.flexor_channel} does not "
                                f"exist; role '{e.emg}' has {n} channels (0..{n - 1})", path)
    for i, b in enumerate(p.blocks):
        for j, t in enumerate(b.trials):
            if not isinstance(t, EsfGraspTrial):
                continue
            key = f"blocks[{i}].trials[{j}]"
            if e is None:
                raise ProtocolError(f"{key}: an esf-grasp trial needs an [esf] section", path)
            _check_named(key, t.kind, "object", t.object, b.factors, p.objects, path)
            if t.condition is None and "condition" not in b.factors:
                raise ProtocolError(f"{key}.condition: an esf-grasp trial needs a condition "
                                    f"({', '.join(ESF_CONDITIONS)}), either as its 'condition' "
                                    "key or as a block factor 'condition'", path)
            for k, level in enumerate(b.factors.get("condition", [])):
                if level not in ESF_CONDITIONS:
                    raise ProtocolError(
                        f"blocks[{i}].factors.condition[{k}]: unknown condition {level!r}; "
                        f"expected one of {', '.join(ESF_CONDITIONS)}."
                        f"{did_you_mean(str(level), ESF_CONDITIONS)}", path)
            names = [t.object] if t.object is not None else [str(o) for o in b.factors["object"]]
            for name in names:
                obj = p.objects[name]
                for attr in _ESF_OBJECT_KEYS:
                    if getattr(obj, attr) is None:
                        raise ProtocolError(
                            f"objects.{name}.{attr}: required for the esf-grasp trial at {key} "
                            f"(an esf-grasp object needs {', '.join(_ESF_OBJECT_KEYS)})", path)


def parse_protocol(data: dict[str, Any], text: str, path: str | Path) -> LoadedProtocol:
    """Validate parsed TOML as a protocol."""
    if "protocol" not in data and "session" in data:
        raise ProtocolError("this is a session script, not a protocol (it has [session])", path)
    model = validate_model(Protocol, data, path)
    _cross_check(model, path)
    return LoadedProtocol(model, text, hashlib.sha256(text.encode()).hexdigest(), str(path))


def load_protocol(path: str | Path) -> LoadedProtocol:
    """Load a protocol file.

    Raises
    ------
    ProtocolError
        With the file, the key path, the bad value and what was expected.
    """
    data, text = read_toml(path)
    return parse_protocol(data, text, path)
