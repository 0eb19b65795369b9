"""Trial kinds of the smart-glove gesture study (paper 003): the ELM training recording and
the gesture trial that drives a robot gripper.

Training (``gesture-calibration``)
    Paper 003 trains the ELM offline on labelled recordings of the three gestures and reports
    a training and a testing accuracy (III: "nearly 94 %" at best). Here each gesture is shown
    on the screen in turn, ``repetitions`` times; the samples of each hold (after
    ``settle_s``) are labelled with the gesture's index. The testing accuracy is on whole
    repetitions held out: ``ceil(test_fraction * repetitions)`` repetitions (every gesture's
    hold of them), chosen with a seeded :class:`~sklearn.model_selection.GroupShuffleSplit`
    over the repetition index, so that no hold has samples on both sides of the split (the
    samples of one hold are nearly alike). The ELM (``[gesture]``: hidden size, ridge,
    random_state) is fitted on the other repetitions, behind a standard scaler when
    ``scaling = "standard"``, and saved with the session as ``gesture:elm``.

Gesture trial (``gesture``)
    One prompted gesture: the cue, ``settle_s`` to form it, then the ``hold_s`` window whose
    every sample the ELM classifies; the majority vote (:func:`handlab.models.gesture.majority_vote`)
    is the trial's prediction, which sends the gripper its command
    (:func:`handlab.models.gesture.gripper_command`); then "relax" and ``rest_s``. Streams ``glove``
    (ADC codes) and ``prediction`` (per-sample label and scores of the hold window); events
    ``cue`` and ``gripper`` (every command asked for: sent or rate-limited).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field

from ..context import TrialContext, TrialFailed
from ..errors import did_you_mean
from ..loop import tick_loop
from ..schema.base import Frozen, NonNegativeSeconds, Repetitions, Seconds
from ..schema.sections import GestureName
from .base import Metric, TrialKind, TrialOutcome, check_named, register_kind

if TYPE_CHECKING:
    import numpy as np

__all__ = ["GestureCalibrationTrial", "GestureTrial", "GestureCalibrationKind", "GestureKind",
           "MODEL_NAME", "make_gesture_model"]


class GestureCalibrationTrial(Frozen):
    """Training recording (paper 003, III): each gesture prompted ``repetitions`` times, the
    samples of each hold recorded with the gesture's label, ``ceil(test_fraction *
    repetitions)`` whole repetitions held out, the ELM fitted on the rest and saved with the
    session; train and test accuracy are reported."""

    kind: Literal["gesture-calibration"]
    instruction: str = "Make each gesture shown on the screen and hold it until it changes."
    repetitions: Repetitions = 5
    settle_s: NonNegativeSeconds = 1.5
    record_s: Seconds = 3.0
    rest_s: NonNegativeSeconds = 2.0
    test_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.3


class GestureTrial(Frozen):
    """One prompted gesture: after ``settle_s`` the ELM classifies every sample of the
    ``hold_s`` window; the gesture with most votes is the trial's prediction (ties: the larger
    summed ELM score) and drives the gripper. ``handover``: the gripper holds an object for the
    subject to take, and recognising the protocol's ``handover_release_on`` gesture releases
    it."""

    kind: Literal["gesture"]
    gesture: GestureName | None = None
    settle_s: NonNegativeSeconds = 1.5
    hold_s: Seconds = 2.0
    rest_s: NonNegativeSeconds = 1.0
    handover: bool = False


MODEL_NAME = "gesture:elm"
_CHANNELS = ["index", "middle", "fsr"]


def make_gesture_model(n_hidden: int, alpha: float, scaling: str, random_state: int) -> Any:
    """The ELM of the protocol, behind a standard scaler when ``scaling == "standard"``."""
    from handlab.models.elm import ELMClassifier

    elm = ELMClassifier(n_hidden=n_hidden, alpha=alpha, random_state=random_state)
    if scaling == "none":
        return elm
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return make_pipeline(StandardScaler(), elm)


class _Glove:
    """The glove, the screen and the trial's ``glove`` stream."""

    def __init__(self, ctx: TrialContext, expected_s: float) -> None:
        spec = ctx.protocol.gesture
        if spec is None:
            raise TrialFailed("the protocol has no [gesture] section")
        self.ctx, self.spec = ctx, spec
        self.glove = ctx.device(spec.input)
        role = ctx.protocol.roles[spec.input]
        self.screen = next((ctx.device(r) for r, s in ctx.protocol.roles.items()
                            if s.kind == "display"), None)
        self.stream = ctx.recorder.stream("glove", list(_CHANNELS), "counts", role.rate_hz,
                                          expected_s=expected_s)
        self.glove.read()                      # what arrived before the trial is not its data

    def cue(self, cue: str, text: str) -> None:
        if self.screen is not None:
            self.screen.show(cue=cue, text=text)
        self.ctx.recorder.event(self.ctx.clock.now(), "cue", cue, {"text": text})

    def tick(self, _t: float) -> bool:
        blk = self.glove.read()
        if len(blk):
            self.stream.append_block(blk.t_s, blk.data)
        return False

    def run_for(self, seconds: float) -> None:
        if seconds > 0:
            tick_loop(self.ctx, self.tick, max_duration_s=seconds)

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Times, shape (n,), and samples, shape (n, 3), with ``t0 < t <= t1``."""
        n = self.stream.n
        t = self.stream.t[:n]
        sel = (t > t0 + 1e-9) & (t <= t1 + 1e-9)
        return t[sel], self.stream.data[:n][sel]


def _scores(model: Any, X: np.ndarray, n_classes: int) -> np.ndarray:
    import numpy as np

    s = np.asarray(model.decision_function(X), dtype=float)
    if s.ndim == 1:                            # two classes: score of class 1 minus class 0
        s = np.column_stack([-0.5 * s, 0.5 * s])
    if s.shape[1] != n_classes:
        raise TrialFailed(f"the gesture model scores {s.shape[1]} classes; the protocol has "
                          f"{n_classes} gestures")
    return s


def _needs_section(spec: Any, protocol: Any, key: str) -> Iterator[str]:
    if protocol.gesture is None:
        yield f"{key}: a {spec.kind} trial needs a [gesture] section"


@register_kind
class GestureCalibrationKind(TrialKind):
    """Record each gesture ``repetitions`` times, fit the ELM, save it with the session."""

    name = "gesture-calibration"

    @classmethod
    def planned_s(cls, spec: Any, protocol: Any) -> float:
        n = len(protocol.gesture.gestures) if getattr(protocol, "gesture", None) else 0
        return spec.repetitions * n * (spec.settle_s + spec.record_s + spec.rest_s)
    spec_model = GestureCalibrationTrial
    measurement = False

    @classmethod
    def preload(cls) -> None:
        import handlab.models.elm  # noqa: F401

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        yield from _needs_section(spec, protocol, key)

    def run(self) -> TrialOutcome:
        import numpy as np

        ctx, s = self.ctx, self.spec
        gestures = list(ctx.protocol.gesture.gestures)
        per = s.settle_s + s.record_s + s.rest_s
        rec = _Glove(ctx, expected_s=per * len(gestures) * s.repetitions + 1)
        g = rec.spec
        ctx.prompter.prompt(ctx.clock.now(), "Training recording: the subject makes each "
                            f"gesture shown ({', '.join(gestures)}), {s.repetitions} times.")
        rec.cue("instruction", s.instruction)
        n_test_reps = math.ceil(s.test_fraction * s.repetitions) if s.test_fraction > 0 else 0
        if n_test_reps >= s.repetitions:
            raise TrialFailed(f"gesture-calibration: test_fraction = {s.test_fraction:g} holds "
                              f"out {n_test_reps} of repetitions = {s.repetitions} whole "
                              "repetitions, leaving none to train on; expected "
                              "ceil(test_fraction * repetitions) < repetitions")
        windows: list[tuple[int, int, float, float]] = []
        for rep in range(s.repetitions):
            for label, gesture in enumerate(gestures):
                t_cue = ctx.clock.now()
                rec.cue(f"calibrate:{gesture}", f"Make the {gesture} gesture and hold it.")
                rec.run_for(s.settle_s + s.record_s)
                windows.append((rep, label, t_cue + s.settle_s,
                                t_cue + s.settle_s + s.record_s))
                rec.cue("rest", "Relax.")
                rec.run_for(s.rest_s)
        parts = [(rec.window(t0, t1)[1], rep, label) for rep, label, t0, t1 in windows]
        X = np.concatenate([x for x, _, _ in parts])
        y = np.concatenate([np.full(len(x), label) for x, _, label in parts])
        groups = np.concatenate([np.full(len(x), rep) for x, rep, _ in parts])
        missing = [gestures[k] for k in range(len(gestures)) if not np.any(y == k)]
        if missing:
            raise TrialFailed(f"the training recording has no samples of {missing}; is the "
                              "glove sending?")
        rs = g.random_state if g.random_state is not None else ctx.random_state
        if s.test_fraction > 0:
            from sklearn.model_selection import GroupShuffleSplit

            split = GroupShuffleSplit(n_splits=1, test_size=s.test_fraction, random_state=rs)
            tr, te = next(split.split(X, y, groups))
            Xtr, ytr, Xte, yte = X[tr], y[tr], X[te], y[te]
            test_reps = sorted(int(r) for r in np.unique(groups[te]))
        else:
            Xtr, ytr, Xte, yte = X, y, X[:0], y[:0]
            test_reps = []
        model = make_gesture_model(g.n_hidden, g.alpha, g.scaling, rs).fit(Xtr, ytr)
        train_acc = float(np.mean(model.predict(Xtr) == ytr))
        test_acc = float(np.mean(model.predict(Xte) == yte)) if len(yte) else float("nan")
        per_gesture = {}
        for k, name in enumerate(gestures):
            sel = yte == k
            per_gesture[name] = float(np.mean(model.predict(Xte[sel]) == k)) if sel.any() \
                else float("nan")
        params = {"n_hidden": g.n_hidden, "alpha": g.alpha, "scaling": g.scaling,
                  "random_state": int(rs), "gestures": gestures, "features": _CHANNELS,
                  "n_train": int(len(ytr)), "n_test": int(len(yte)),
                  "split": "repetition", "test_repetitions": test_reps,
                  "train_accuracy": train_acc, "test_accuracy": test_acc}
        ctx.save_model(MODEL_NAME, "elm", params, model)
        summary = dict(params)
        summary["test_accuracy_by_gesture"] = per_gesture
        summary["samples_by_gesture"] = {name: int(np.sum(y == k))
                                         for k, name in enumerate(gestures)}
        return TrialOutcome(summary=summary)


@register_kind
class GestureKind(TrialKind):
    """One prompted gesture, classified over the hold window; the result drives the gripper."""

    name = "gesture"

    @classmethod
    def planned_s(cls, spec: Any, protocol: Any) -> float:
        return spec.settle_s + spec.hold_s + spec.rest_s
    spec_model = GestureTrial
    metrics = {
        "accuracy": Metric(("predicted", "predicted_label", "correct", "sample_accuracy",
                            "n_samples"),
                           "the ELM's majority vote over the hold window, whether it is the "
                           "prompted gesture (0/1), and the share of the window's samples "
                           "classified correctly"),
        "confusion-matrix": Metric(("predicted", "predicted_label"),
                                   "prompted against recognised gesture"),
        "gripper-commands": Metric(("gripper_command", "gripper_sent"),
                                   "the gripper command the recognised gesture sent (0/1: "
                                   "sent, or held back by the rate limit or 'none')"),
    }

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        g = protocol.gesture
        if g is None:
            yield from _needs_section(spec, protocol, key)
            return
        yield from check_named(key, spec.kind, "gesture", spec.gesture, block.factors,
                               dict.fromkeys(g.gestures))
        factors = key.rsplit(".trials", 1)[0] + ".factors"
        for k, level in enumerate(block.factors.get("gesture", [])):
            if str(level) not in g.gestures:
                yield (f"{factors}.gesture[{k}]: unknown gesture {level!r}; gestures declared "
                       f"under [gesture]: {', '.join(g.gestures)}."
                       f"{did_you_mean(str(level), g.gestures)}")
        if spec.handover and g.output is None:
            yield f"{key}.handover: a hand-over needs a gripper (gesture.output)"

    def run(self) -> TrialOutcome:
        import numpy as np

        from handlab.models.gesture import gripper_command, majority_vote

        ctx, s = self.ctx, self.spec
        g = ctx.protocol.gesture
        gestures = list(g.gestures)
        gesture = s.gesture or str(ctx.entry.conditions["gesture"])
        if gesture not in gestures:
            raise TrialFailed(f"gesture {gesture!r} is not one of the protocol's {gestures}")
        label = gestures.index(gesture)
        model = ctx.models.load_model(ctx.entry.subject, MODEL_NAME)
        gripper = ctx.device(g.output) if g.output else None
        rec = _Glove(ctx, expected_s=s.settle_s + s.hold_s + s.rest_s + 1)
        if gripper is not None:
            gripper.drain_log()                # left over from an attempt that failed
        if s.handover and gripper is not None:
            ctx.prompter.prompt(ctx.clock.now(), "Hand-over: put the object in the gripper; "
                                "the subject will take it.")
            gripper.command("close", ctx.clock.now())
        t_cue = ctx.clock.now()
        rec.cue(f"gesture:{gesture}", f"Make the {gesture} gesture.")
        rec.run_for(s.settle_s + s.hold_s)
        t0, t1 = t_cue + s.settle_s, t_cue + s.settle_s + s.hold_s
        t_win, X = rec.window(t0, t1)
        if len(X) == 0:
            raise TrialFailed(f"no glove samples in the hold window {t0:.2f} .. {t1:.2f} s")
        scores = _scores(model, X, len(gestures))
        per_sample = np.argmax(scores, axis=1)
        predicted, votes = majority_vote(per_sample, scores, len(gestures))
        pred = ctx.recorder.stream("prediction", ["label"] + [f"score_{n}" for n in gestures],
                                   "label", ctx.protocol.roles[g.input].rate_hz,
                                   expected_s=s.hold_s + 1)
        pred.append_block(t_win, np.column_stack([per_sample, scores]))
        name = gestures[predicted]
        command = gripper_command(name, g.commands, handover=s.handover,
                                  release_on=g.handover_release_on)
        t_dec = ctx.clock.now()
        ctx.recorder.event(t_dec, "decision", name, {"votes": votes.tolist(),
                                                     "correct": predicted == label})
        sent = False
        if gripper is not None and command != "none":
            sent = gripper.command(command, t_dec)
        rec.cue("rest", "Relax.")
        rec.run_for(s.rest_s)
        if gripper is not None:
            for t, cmd, status in gripper.drain_log():
                ctx.recorder.event(t, "gripper", cmd, {"status": status, "gesture": name})
        res = {"gesture": gesture, "label": label, "repetition": ctx.entry.repetition,
               "predicted": name, "predicted_label": predicted,
               "correct": int(predicted == label),
               "sample_accuracy": float(np.mean(per_sample == label)),
               "n_samples": int(len(X)), "votes": votes.tolist(),
               "gripper_command": command, "gripper_sent": int(sent),
               "handover": int(s.handover), "hold_start_s": t0, "hold_end_s": t1}
        return TrialOutcome(summary={"gesture": gesture, "predicted": name,
                                     "correct": bool(predicted == label),
                                     "gripper_command": command, "gripper_sent": sent},
                            results=[res])
