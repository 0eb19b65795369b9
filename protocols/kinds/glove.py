"""Trial kinds of the assist-as-needed glove study (paper 000): estimator calibration,
online estimation (verification and comparison), reference force and AAN grasps."""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import Field

from ..context import TrialContext, TrialFailed
from ..loop import tick_loop
from ..schema.base import Frozen, SampleCount, Seconds
from .base import Metric, TrialKind, TrialOutcome, check_named, register_kind

if TYPE_CHECKING:
    import numpy as np

__all__ = ["EstimatorCalibrationTrial", "GraspEstimateTrial", "ReferenceForceTrial",
           "AssistGraspTrial", "EstimatorCalibrationKind", "GraspEstimateKind",
           "ReferenceForceKind", "AssistGraspKind", "RBF_MODEL", "BP_MODEL",
           "reference_model_name"]


class EstimatorCalibrationTrial(Frozen):
    """Press an object with varying strength while EMG and FSR are recorded; pair them at the
    FSR rate and fit the force estimators (paper 000: 500 s, 900 pairs train, 100 hold-out)."""

    kind: Literal["estimator-calibration"]
    object: str | None = None
    duration_s: Seconds = 500.0
    n_train: SampleCount = 900
    n_holdout: SampleCount = 100
    instruction: str = "Press the object from both sides, varying your strength."


class GraspEstimateTrial(Frozen):
    """Grasp and hold an object; the estimators run online next to the FSR."""

    kind: Literal["grasp-estimate"]
    phase: Literal["verification", "comparison"]
    object: str | None = None
    duration_s: Seconds = 60.0


class ReferenceForceTrial(Frozen):
    """Measure the force needed to grasp an object: by FSR, or by EMG where contact is poor."""

    kind: Literal["reference-force"]
    object: str | None = None
    duration_s: Seconds = 20.0
    source: Literal["fsr", "emg", "auto"] = "auto"
    poor_contact_ratio: Annotated[float, Field(gt=0, lt=1)] = 0.5


class AssistGraspTrial(Frozen):
    """Grasp with the glove closed; it supplies F_ref - F_EMG (assist as needed)."""

    kind: Literal["aan-grasp"]
    object: str | None = None
    duration_s: Seconds = 60.0
    grasp: Literal["palmar", "pincer"] | None = None


_MSE = Metric(("mse_rbf_n2", "mse_bp_n2"),
              "mean squared error of the RBF and BP force estimates against the FSR (N^2)")
_REFERENCE = Metric(("f_ref_n", "source"),
                    "force needed to grasp the object (N) and where it was measured (fsr/emg)")


def _glove_problems(spec: Any, protocol: Any, block: Any, key: str) -> Iterator[str]:
    """A glove-study trial names an object (key or block factor) and needs [estimator]."""
    yield from check_named(key, spec.kind, "object", spec.object, block.factors,
                           protocol.objects)
    if protocol.estimator is None:
        yield f"{key}: a {spec.kind} trial needs an [estimator] section"

RBF_MODEL = "estimator:rbf"
BP_MODEL = "estimator:bp"


def reference_model_name(obj: str) -> str:
    return f"reference-force:{obj}"


def _roles(ctx: TrialContext) -> tuple[str, str, str | None]:
    p = ctx.protocol
    emg = p.estimator.input
    glove = next(r for r, s in p.roles.items() if s.kind == "glove")
    screen = next((r for r, s in p.roles.items() if s.kind == "display"), None)
    return emg, glove, screen


class _Recording:
    """Drains EMG and FSR every tick into the trial's streams."""

    def __init__(self, ctx: TrialContext, total_s: float) -> None:
        import numpy as np

        emg_role, glove_role, screen_role = _roles(ctx)
        self.ctx = ctx
        self.emg = ctx.device(emg_role)
        self.glove = ctx.device(glove_role)
        self.screen = ctx.device(screen_role) if screen_role else None
        spec = ctx.protocol.roles[emg_role]
        g = ctx.protocol.roles[glove_role]
        rec = ctx.recorder
        self.r_emg = ctx.emg_stream(emg_role, expected_s=total_s)
        self.r_fsr = rec.stream("fsr", list(g.fingers), "N", g.fsr_rate_hz, expected_s=total_s)
        self.window = ctx.protocol.estimator.rms_window_samples
        self.last_emg = np.zeros((0, spec.channels))
        self.emg.read()
        self.glove.read_fsr()

    def cue(self, cue: str, text: str) -> None:
        if self.screen is not None:
            self.screen.show(cue=cue, text=text)
        self.ctx.recorder.event(self.ctx.clock.now(), "cue", cue, {"text": text})

    def tick(self) -> None:
        blk = self.emg.read()
        if len(blk.t_s):
            self.r_emg.append_block(blk.t_s, blk.data)
        fb = self.glove.read_fsr()
        if len(fb.t_s):
            self.r_fsr.append_block(fb.t_s, fb.data)

    def rms_now(self) -> np.ndarray | None:
        """EMG RMS over the last ``window`` samples (None until the window is full)."""
        import numpy as np

        n = self.r_emg.n
        if n < self.window:
            return None
        x = self.r_emg.data[n - self.window:n].astype(np.float64)
        return np.sqrt(np.mean(x * x, axis=0))

    def pairs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        from handlab.models.pairing import pair_emg_fsr

        return pair_emg_fsr(self.r_emg.t[: self.r_emg.n], self.r_emg.data[: self.r_emg.n],
                            self.r_fsr.t[: self.r_fsr.n], self.r_fsr.data[: self.r_fsr.n],
                            window=self.window)


def _hand_object(ctx: TrialContext, name: str) -> None:
    obj = ctx.protocol.objects[name]
    ctx.prompter.prompt(ctx.clock.now(), f"Place the {name} in front of the subject.",
                        action="hand-object", object=name, shape=obj.shape,
                        width_mm=obj.grasp_width_mm)


def _object(ctx: TrialContext, spec_object: str | None) -> str:
    return spec_object or str(ctx.entry.conditions["object"])


def _mse(a: np.ndarray, b: np.ndarray) -> float:
    import numpy as np

    return float(np.mean((np.asarray(a) - np.asarray(b)) ** 2)) if len(a) else float("nan")


@register_kind
class EstimatorCalibrationKind(TrialKind):
    """Press the object with varying strength for ``duration_s``; pair EMG RMS with F_FSR at
    the FSR rate; the first ``n_train`` pairs train the RBF and BP networks, the next
    ``n_holdout`` (recorded after them: a hold-out in time) give the hold-out MSE."""

    name = "estimator-calibration"
    spec_model = EstimatorCalibrationTrial
    measurement = False

    @classmethod
    def preload(cls) -> None:
        import handlab.models.rbf  # noqa: F401
    metrics = {"mse": _MSE,
               "estimated-force": Metric(("mean_f_fsr_n",),
                                         "mean FSR force over the recording (N)")}

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        yield from _glove_problems(spec, protocol, block, key)
        rate = next((r.fsr_rate_hz for r in protocol.roles.values() if r.kind == "glove"), None)
        if rate is not None and spec.n_train + spec.n_holdout > spec.duration_s * rate:
            yield (f"{key}.n_train: {spec.n_train} + n_holdout {spec.n_holdout} pairs need "
                   f"{(spec.n_train + spec.n_holdout) / rate:g} s at the FSR rate of "
                   f"{rate:g} Hz; duration_s is {spec.duration_s:g}")

    def run(self) -> TrialOutcome:
        import numpy as np

        ctx, s = self.ctx, self.spec
        name = _object(ctx, s.object)
        est = ctx.protocol.estimator
        _hand_object(ctx, name)
        rec = _Recording(ctx, s.duration_s + 1)
        ctx.rig.safe_state()                # the glove gives no force while it is trained
        rec.cue("press-varying", s.instruction)
        tick_loop(ctx, lambda t: (rec.tick(), False)[1], max_duration_s=s.duration_s)
        rec.cue("release", "Relax.")
        X, y, _ = rec.pairs()
        need = s.n_train + s.n_holdout
        if len(X) < need:
            raise TrialFailed(f"calibration gave {len(X)} EMG/FSR pairs; {need} are needed")
        X, y = X[-need:], y[-need:]
        Xtr, ytr, Xho, yho = X[:s.n_train], y[:s.n_train], X[s.n_train:], y[s.n_train:]
        from handlab.models.rbf import RBFNetworkRegressor, make_bp_network

        rbf = RBFNetworkRegressor(n_centers=est.rbf_centers, random_state=ctx.random_state)
        rbf.fit(Xtr, ytr)
        bp = make_bp_network(hidden_layer_sizes=tuple(est.bp_hidden),
                             random_state=ctx.random_state).fit(Xtr, ytr)
        m_rbf, m_bp = _mse(rbf.predict(Xho), yho), _mse(bp.predict(Xho), yho)
        ctx.save_model(RBF_MODEL, "rbf", {"n_train": s.n_train, "mse_holdout_n2": m_rbf}, rbf)
        ctx.save_model(BP_MODEL, "bp", {"n_train": s.n_train, "mse_holdout_n2": m_bp}, bp)
        _hand_object_away(ctx)
        return TrialOutcome(
            summary={"object": name, "pairs": int(len(X)), "mse_rbf_n2": m_rbf,
                     "mse_bp_n2": m_bp},
            results=[{"phase": "calibration", "object": name, "mse_rbf_n2": m_rbf,
                      "mse_bp_n2": m_bp, "n_train": s.n_train, "n_holdout": s.n_holdout,
                      "mean_f_fsr_n": float(np.mean(y))}])


def _hand_object_away(ctx: TrialContext) -> None:
    ctx.prompter.prompt(ctx.clock.now(), "Take the object away.", action="take-object")


def _record_grasp(ctx: TrialContext, name: str, cue: str, text: str,
                  duration_s: float) -> _Recording:
    """Hand the object over, record a grasp of ``duration_s`` with the glove passive, release."""
    _hand_object(ctx, name)
    rec = _Recording(ctx, duration_s + 1)
    ctx.rig.safe_state()
    rec.cue(cue, text)
    tick_loop(ctx, lambda t: (rec.tick(), False)[1], max_duration_s=duration_s)
    rec.cue("release", "Release.")
    return rec


@register_kind
class GraspEstimateKind(TrialKind):
    """Grasp and hold; F_EMG of both networks next to F_FSR (inter-session verification on
    the wood block and the screwdriver, the estimator comparison on four objects)."""

    name = "grasp-estimate"
    spec_model = GraspEstimateTrial
    metrics = {"mse": _MSE,
               "estimated-force": Metric(("mean_f_fsr_n", "mean_f_emg_n"),
                                         "mean FSR force and mean EMG force estimate (N)")}

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        yield from _glove_problems(spec, protocol, block, key)

    def run(self) -> TrialOutcome:
        import numpy as np

        ctx, s = self.ctx, self.spec
        name = _object(ctx, s.object)
        rbf = ctx.models.load_model(ctx.entry.subject, RBF_MODEL)
        bp = ctx.models.load_model(ctx.entry.subject, BP_MODEL)
        rec = _record_grasp(ctx, name, "grasp-hold", f"Grasp the {name} and hold it.",
                            s.duration_s)
        X, y, t = rec.pairs()
        hold = t >= t[0] + 2.0 if len(t) else t      # leave the first 2 s (the grasp) out
        f_rbf, f_bp = rbf.predict(X), bp.predict(X)
        est = ctx.recorder.stream("estimate", ["f_fsr_n", "f_emg_rbf_n", "f_emg_bp_n"], "N",
                                  ctx.protocol.roles[_roles(ctx)[1]].fsr_rate_hz)
        for row in zip(t, y, f_rbf, f_bp):
            est.append_row(row[0], row[1:])
        _hand_object_away(ctx)
        res = {"phase": s.phase, "object": name,
               "mse_rbf_n2": _mse(f_rbf[hold], y[hold]), "mse_bp_n2": _mse(f_bp[hold], y[hold]),
               "mean_f_fsr_n": float(np.mean(y[hold])), "mean_f_emg_n": float(np.mean(f_rbf[hold]))}
        return TrialOutcome(summary=dict(res), results=[res])


@register_kind
class ReferenceForceKind(TrialKind):
    """The force needed to grasp an object, by FSR, or by EMG where contact is poor."""

    name = "reference-force"
    spec_model = ReferenceForceTrial
    metrics = {"reference-force": _REFERENCE,
               "estimated-force": Metric(("mean_f_fsr_n", "mean_f_emg_n"),
                                         "mean FSR force and mean EMG force estimate (N)")}

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        yield from _glove_problems(spec, protocol, block, key)

    def run(self) -> TrialOutcome:
        import numpy as np

        ctx, s = self.ctx, self.spec
        name = _object(ctx, s.object)
        rbf = ctx.models.load_model(ctx.entry.subject, RBF_MODEL)
        rec = _record_grasp(ctx, name, "grasp-reference",
                            f"Grasp the {name} as you would to lift it.", s.duration_s)
        X, y, t = rec.pairs()
        hold = t >= t[0] + 3.0
        f_fsr, f_emg = float(np.mean(y[hold])), float(np.mean(rbf.predict(X[hold])))
        source = s.source
        if source == "auto":
            source = "emg" if f_fsr < s.poor_contact_ratio * f_emg else "fsr"
        f_ref = f_emg if source == "emg" else f_fsr
        ctx.save_model(reference_model_name(name), "reference-force",
                       {"f_ref_n": f_ref, "source": source}, f_ref)
        _hand_object_away(ctx)
        res = {"phase": "reference", "object": name, "f_ref_n": f_ref, "source": source,
               "mean_f_fsr_n": f_fsr, "mean_f_emg_n": f_emg}
        return TrialOutcome(summary=dict(res), results=[res])


@register_kind
class AssistGraspKind(TrialKind):
    """AAN grasp: the glove stays closed and supplies F_assist = F_ref - F_EMG every tick."""

    name = "aan-grasp"
    spec_model = AssistGraspTrial
    metrics = {"assist-share": Metric(("mean_assist_n", "assist_share"),
                                      "mean glove assistance (N) and its share of F_ref"),
               "reference-force": _REFERENCE,
               "estimated-force": Metric(("mean_f_emg_n", "mean_f_fsr_n"),
                                         "mean EMG force estimate and mean FSR force (N)")}

    @classmethod
    def check(cls, spec, protocol, block, key) -> Iterator[str]:
        yield from _glove_problems(spec, protocol, block, key)
        if protocol.assist is None:
            yield f"{key}: an aan-grasp trial needs an [assist] section"

    def run(self) -> TrialOutcome:
        import numpy as np

        from handlab.models.assist import AssistController

        ctx, s = self.ctx, self.spec
        p = ctx.protocol
        name = _object(ctx, s.object)
        online = ctx.models.load_model(ctx.entry.subject,
                                       RBF_MODEL if p.estimator.online == "rbf" else BP_MODEL)
        f_ref = float(ctx.models.load_model(ctx.entry.subject, reference_model_name(name)))
        grasp = s.grasp or p.assist.grasp
        ctl = AssistController(f_ref_n=f_ref, f_max_n=p.assist.max_total_n, grasp=grasp)
        _hand_object(ctx, name)
        rec = _Recording(ctx, s.duration_s + 1)
        cmd = ctx.recorder.stream("assist", ["f_emg_n", "f_assist_n", "thumb_n", "index_n",
                                             "middle_n"], "N", ctx.control_rate_hz,
                                  expected_s=s.duration_s + 1)
        rec.cue("grasp-weak", f"Grasp the {name} and hold it; the glove helps.")
        glove = rec.glove

        def on_tick(t: float) -> bool:
            rec.tick()
            u = rec.rms_now()
            if u is None:
                return False
            f_emg = float(online.predict_one(u)) if hasattr(online, "predict_one") else \
                float(online.predict(u[None, :])[0])
            c = ctl.step(f_emg)
            sent = glove.command_forces([c.thumb_n, c.index_n, c.middle_n])
            cmd.append_row(t, (f_emg, sum(sent), *sent))
            return False

        tick_loop(ctx, on_tick, max_duration_s=s.duration_s)
        ctx.rig.safe_state()
        rec.cue("release", "Release.")
        _hand_object_away(ctx)
        a = cmd.data[: cmd.n]
        settled = a[cmd.t[: cmd.n] >= cmd.t[0] + 3.0] if cmd.n else a
        mean_assist = float(np.mean(settled[:, 1])) if len(settled) else float("nan")
        fsr = rec.r_fsr.data[: rec.r_fsr.n].sum(axis=1)
        res = {"phase": "aan", "object": name, "grasp": grasp, "f_ref_n": f_ref,
               "mean_assist_n": mean_assist, "assist_share": mean_assist / f_ref,
               "mean_f_emg_n": float(np.mean(settled[:, 0])) if len(settled) else float("nan"),
               "mean_f_fsr_n": float(np.mean(fsr)) if len(fsr) else float("nan")}
        return TrialOutcome(summary=dict(res), results=[res])
