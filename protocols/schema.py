"""Pydantic schema of a handlab protocol file.

A protocol is a TOML file with the sections ``[protocol]``, ``[roles.*]``, ``[signal.*]``,
``[decoder]``, ``[controller]``, ``[feedback]``, ``[objects.*]``, ``[[blocks]]`` (each with a
list of ``trials``) and ``[analysis]``. Every model is frozen and forbids unknown keys, so a typo
is an error rather than a silently ignored setting.
"""

from __future__ import annotations

from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, model_validator

from handlab.models.patterns import FIT_MAX_SAMPLES as _FIT_MAX_SAMPLES
from handlab.models.patterns import SEARCH_MAX_SAMPLES as _SEARCH_MAX_SAMPLES

__all__ = [
    "MotionPatternCalibrationTrial",
    "MotionPatternSvmTrial",
    "SmartGloveRole",
    "GripperRole",
    "GestureRecognitionSpec",
    "GestureCalibrationTrial",
    "GestureTrial",
    "Frozen",
    "ProtocolInfo",
    "EmgRole",
    "HandRole",
    "VibrotactileRole",
    "ImuRole",
    "GloveRole",
    "ForceEstimatorSpec",
    "AssistControllerSpec",
    "EstimatorCalibrationTrial",
    "GraspEstimateTrial",
    "ReferenceForceTrial",
    "AssistGraspTrial",
    "DisplayRole",
    "SupervisedNMFDecoderSpec",
    "NMFLRDecoderSpec",
    "PostureCompensationSpec",
    "ScreenGuidedCalibrationTrial",
    "ReachTargetTrial",
    "HoldPostureTrial",
    "RoleSpec",
    "SignalStep",
    "SignalSpec",
    "SynergyDecoderSpec",
    "SynergyVelocityControllerSpec",
    "VibrotactileErrorFeedbackSpec",
    "ObjectSpec",
    "InstructTrial",
    "RestTrial",
    "SynergyCalibrationTrial",
    "TrackForceLevelsTrial",
    "TrialSpec",
    "TRIAL_KINDS",
    "Block",
    "AnovaSpec",
    "AnalysisSpec",
    "Protocol",
    "StimulatorRole",
    "ProstheticHandRole",
    "VibrationMotorsRole",
    "StimulationGradeSpec",
    "EsfSpec",
    "EsfGraspTrial",
    "ESF_CONDITIONS",
]

PositiveFloat = Annotated[float, Field(gt=0)]
NonNegativeFloat = Annotated[float, Field(ge=0)]
PositiveInt = Annotated[int, Field(gt=0)]
Slug = Annotated[str, Field(pattern=r"^[a-z0-9][a-z0-9_\-]*$", max_length=64)]
FINGERS = ("thumb", "index", "middle", "ring", "little")
Finger = Literal["thumb", "index", "middle", "ring", "little"]


class Frozen(BaseModel):
    """Base of every configuration model: frozen, unknown keys forbidden."""

    model_config = ConfigDict(frozen=True, extra="forbid")


class ProtocolInfo(Frozen):
    id: Slug
    title: str
    source: str | None = None
    version: str = "1"
    description: str = ""
    control_rate_hz: PositiveFloat
    subjects_planned: PositiveInt | None = None


# -- roles --------------------------------------------------------------------------------------


class EmgRole(Frozen):
    kind: Literal["emg"]
    channels: PositiveInt
    rate_hz: PositiveFloat
    channel_labels: list[str] | None = None
    units: Literal["V", "normalised", "int8"] = "V"

    @model_validator(mode="after")
    def _labels_match(self) -> "EmgRole":
        if self.channel_labels is not None and len(self.channel_labels) != self.channels:
            raise ValueError(
                f"channel_labels has {len(self.channel_labels)} entries but channels = "
                f"{self.channels}; expected one label per channel"
            )
        return self


class HandRole(Frozen):
    kind: Literal["hand"]
    fingers: list[Finger] = Field(default_factory=lambda: list(FINGERS), min_length=1)
    joints_per_finger: PositiveInt = 3
    force_sensors: list[Finger] = Field(default_factory=list)
    force_axes: Literal[1, 3] = 3
    force_rate_hz: PositiveFloat = 100.0


class VibrotactileRole(Frozen):
    kind: Literal["vibrotactile"]
    period_s: PositiveFloat = 1.0
    motors: PositiveInt = 1


class GloveRole(Frozen):
    """A soft robotic glove with per-finger force actuation and fingertip FSRs, reached
    through its control box."""

    kind: Literal["glove"]
    fingers: list[Literal["thumb", "index", "middle"]] = Field(
        default_factory=lambda: ["thumb", "index", "middle"], min_length=1)
    fsr_range_n: PositiveFloat = 20.0
    fsr_rate_hz: PositiveFloat = 2.0


class ImuRole(Frozen):
    kind: Literal["imu"]
    rate_hz: PositiveFloat = 50.0
    channels: list[str] = Field(default_factory=lambda: ["qw", "qx", "qy", "qz", "ax", "ay",
                                                         "az", "gx", "gy", "gz"])


class DisplayRole(Frozen):
    kind: Literal["display"]
    shows: list[str] = Field(default_factory=list)


class SmartGloveRole(Frozen):
    """A smart glove (paper 003): flex sensors on the index and middle fingers through an
    ADS1015 12-bit ADC, an FSR on the thumb, an Arduino printing one line per sample
    (the line protocol of :mod:`devices.smart_glove`)."""

    kind: Literal["smart-glove"]
    flex_fingers: list[Literal["index", "middle"]] = Field(
        default_factory=lambda: ["index", "middle"], min_length=2, max_length=2)
    flex_adc: Literal["ADS1015"] = "ADS1015"
    flex_adc_bits: Literal[12] = 12
    flex_full_scale_v: PositiveFloat = 2.048
    fsr_finger: Literal["thumb"] = "thumb"
    fsr_adc_bits: Literal[10] = 10
    rate_hz: PositiveFloat = 50.0

    @model_validator(mode="after")
    def _fingers(self) -> "SmartGloveRole":
        if sorted(self.flex_fingers) != ["index", "middle"]:
            raise ValueError(f"flex_fingers {self.flex_fingers} must be ['index', 'middle'] "
                             "(one flex sensor on each)")
        return self


class GripperRole(Frozen):
    """A robot gripper taking the commands open, close and release. Its safe state (hold,
    the default, or open) and its rate limit are set by the session script's binding
    (``safe``, ``limits.min_interval_s``), never by the protocol."""

    kind: Literal["gripper"]


class StimulatorRole(Frozen):
    """An electro-cutaneous stimulator (paper 001): one electrode per finger group, a biphasic
    square carrier. ``channels`` maps electrode labels to the motor whose base-joint torque each
    codes, in the order thumb, index, other three. The current and voltage asked for are
    clipped to the device's caps (8 mA, 20 V) at the device, whatever the protocol says."""

    kind: Literal["stimulator"]
    channels: dict[str, Literal["thumb", "index", "others"]] = Field(
        default_factory=lambda: {"A": "thumb", "B": "index", "C": "others"})
    carrier_hz: PositiveFloat = 1000.0
    current_ma: PositiveFloat = 8.0
    voltage_v: PositiveFloat = 20.0
    latency_s: NonNegativeFloat = 0.05

    @model_validator(mode="after")
    def _order(self) -> "StimulatorRole":
        if list(self.channels.values()) != ["thumb", "index", "others"]:
            raise ValueError(f"channels {self.channels} must code thumb, index and others, "
                             "in that order (one electrode each)")
        return self


class ProstheticHandRole(Frozen):
    """A prosthetic hand with one motor per finger group, position sensors and base-joint
    torque sensors (HIT/DLR Prosthetic Hand II). The per-motor force cap is the device's."""

    kind: Literal["prosthetic-hand"]
    motors: list[Literal["thumb", "index", "others"]] = Field(
        default_factory=lambda: ["thumb", "index", "others"])

    @model_validator(mode="after")
    def _motors(self) -> "ProstheticHandRole":
        if self.motors != ["thumb", "index", "others"]:
            raise ValueError(f"motors {self.motors} must be ['thumb', 'index', 'others'] "
                             "(the three motors of the hand, in that order)")
        return self


class VibrationMotorsRole(Frozen):
    """Vibration motors, one per finger group (paper 001's vibrotactile condition), each
    driven at the frequency of a stimulation grade."""

    kind: Literal["vibration-motors"]
    motors: dict[str, Literal["thumb", "index", "others"]] = Field(
        default_factory=lambda: {"A": "thumb", "B": "index", "C": "others"})

    @model_validator(mode="after")
    def _order(self) -> "VibrationMotorsRole":
        if list(self.motors.values()) != ["thumb", "index", "others"]:
            raise ValueError(f"motors {self.motors} must code thumb, index and others, in "
                             "that order (one motor each)")
        return self


RoleSpec = Annotated[
    Union[EmgRole, HandRole, VibrotactileRole, ImuRole, GloveRole, DisplayRole,
          SmartGloveRole, GripperRole, StimulatorRole, ProstheticHandRole,
          VibrationMotorsRole],
    Field(discriminator="kind")
]


# -- signal chain --------------------------------------------------------------------------------


class NotchStep(Frozen):
    kind: Literal["notch"]
    freq_hz: PositiveFloat
    quality: PositiveFloat = 30.0


class HighpassStep(Frozen):
    kind: Literal["highpass"]
    cutoff_hz: PositiveFloat
    order: PositiveInt = 4


class LowpassStep(Frozen):
    kind: Literal["lowpass"]
    cutoff_hz: PositiveFloat
    order: PositiveInt = 4


class BandpassStep(Frozen):
    kind: Literal["bandpass"]
    low_hz: PositiveFloat
    high_hz: PositiveFloat
    order: PositiveInt = 4

    @model_validator(mode="after")
    def _ordered(self) -> "BandpassStep":
        if self.low_hz >= self.high_hz:
            raise ValueError(f"low_hz ({self.low_hz}) must be below high_hz ({self.high_hz})")
        return self


class RmsStep(Frozen):
    kind: Literal["rms"]
    window_s: PositiveFloat


class MavStep(Frozen):
    kind: Literal["mav"]
    window_s: PositiveFloat | None = None
    window_samples: PositiveInt | None = None

    @model_validator(mode="after")
    def _one_window(self) -> "MavStep":
        if (self.window_s is None) == (self.window_samples is None):
            raise ValueError("give exactly one of window_s and window_samples")
        return self


SignalStep = Annotated[
    Union[NotchStep, HighpassStep, LowpassStep, BandpassStep, RmsStep, MavStep],
    Field(discriminator="kind"),
]


class SignalSpec(Frozen):
    """The streaming chain applied to one input role."""

    steps: list[SignalStep] = Field(min_length=1)


# -- decoder, controller, feedback ---------------------------------------------------------------


class SynergyDecoderSpec(Frozen):
    """NMF muscle-synergy myocontrol (paper 002, eq. 3-4)."""

    kind: Literal["synergy-nmf"]
    input: str = "emg"
    n_synergies: PositiveInt = 2
    sigma_range: tuple[float, float] = (-0.5, 0.5)
    flexor_channel: int = Field(0, ge=0)
    extensor_channel: int = Field(1, ge=0)
    closing: Literal["flexor", "extensor"] = "flexor"

    @model_validator(mode="after")
    def _check(self) -> "SynergyDecoderSpec":
        if self.sigma_range[0] >= self.sigma_range[1]:
            raise ValueError(f"sigma_range {list(self.sigma_range)} must be increasing")
        if self.flexor_channel == self.extensor_channel:
            raise ValueError("flexor_channel and extensor_channel must differ")
        return self


class SupervisedNMFDecoderSpec(Frozen):
    """Supervised NMF (paper 004, eq. 5-7): S from prompted activations, y = M S u."""

    kind: Literal["supervised-nmf"]
    input: str = "emg"
    n_movements: Literal[4] = 4


class NMFLRDecoderSpec(Frozen):
    """NMF followed by linear regression (paper 004, eq. 8-10): y = M B^T S u."""

    kind: Literal["nmf-lr"]
    input: str = "emg"
    n_movements: Literal[4] = 4


CursorDecoderSpec = Annotated[Union[SupervisedNMFDecoderSpec, NMFLRDecoderSpec],
                              Field(discriminator="kind")]


class PostureCompensationSpec(Frozen):
    """IMU posture compensation of the EMG envelope (paper 004, eq. 3; PROTOCOLS.md 4)."""

    kind: Literal["imu-posture"]
    imu: str = "imu"
    form: Literal["offset", "printed"] = "offset"


class ForceEstimatorSpec(Frozen):
    """EMG -> grip force estimators of paper 000: RBF network (and the BP network compared)."""

    kind: Literal["emg-force"]
    input: str = "emg"
    rms_window_samples: PositiveInt = 100
    rbf_centers: PositiveInt = 60
    bp_hidden: list[PositiveInt] = Field(default_factory=lambda: [50, 10], min_length=1)
    online: Literal["rbf", "bp"] = "rbf"


class AssistControllerSpec(Frozen):
    """Assist as needed (paper 000, eq. 5-7): F_assist = F_ref - F_EMG, clipped, split."""

    kind: Literal["assist-as-needed"]
    output: str = "glove"
    grasp: Literal["palmar", "pincer"] = "palmar"
    max_total_n: PositiveFloat = 30.0


class SynergyVelocityControllerSpec(Frozen):
    """Postural-synergy joint-velocity controller with contact-dependent gain (eq. 5-7)."""

    kind: Literal["synergy-velocity"]
    output: str = "hand"
    dead_zone: tuple[float, float] = (-0.1, 0.1)
    k_gain_rad_s: PositiveFloat = 2.0
    gamma: PositiveFloat = 10.0
    contact_threshold_n: PositiveFloat = 0.05
    active_fingers: list[Finger] = Field(default_factory=lambda: ["thumb", "index", "middle"])

    @model_validator(mode="after")
    def _check(self) -> "SynergyVelocityControllerSpec":
        if self.dead_zone[0] >= self.dead_zone[1]:
            raise ValueError(f"dead_zone {list(self.dead_zone)} must be increasing (s1 < s2)")
        return self


class VibrotactileErrorFeedbackSpec(Frozen):
    """Duty-cycle vibrotactile feedback of the force error plus its sign on a screen (eq. 8)."""

    kind: Literal["vibrotactile-error"]
    actuator: str = "vibration"
    display: str | None = "screen"
    finger: Finger = "thumb"
    beta_n: PositiveFloat = 0.03
    c_norm_n: PositiveFloat = 0.2
    period_s: PositiveFloat = 1.0

    @model_validator(mode="after")
    def _check(self) -> "VibrotactileErrorFeedbackSpec":
        if self.c_norm_n <= self.beta_n:
            raise ValueError(f"c_norm_n ({self.c_norm_n}) must exceed beta_n ({self.beta_n})")
        return self


GestureName = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_\-]*$", max_length=32)]


class GestureRecognitionSpec(Frozen):
    """ELM gesture recognition on a smart glove and the gripper it drives (paper 003).

    ``gestures`` lists the gesture names by label (0, 1, 2...). The ELM (input weights and
    biases uniform in [-1, 1], sigmoid, beta = pinv(H) T, class = argmax) gets one sample's
    ADC codes ``index, middle, fsr`` as features, standardised first when ``scaling`` is
    ``"standard"``. ``commands`` maps a recognised gesture to a gripper command (``"none"``:
    no command); in a hand-over trial a recognised ``handover_release_on`` gesture sends
    ``release`` instead.
    """

    kind: Literal["elm-gestures"]
    input: str = "glove"
    output: str | None = "gripper"
    gestures: list[GestureName] = Field(default_factory=lambda: ["relaxed", "fist", "pinch"],
                                        min_length=2)
    n_hidden: PositiveInt = 20
    alpha: NonNegativeFloat = 0.0
    scaling: Literal["standard", "none"] = "standard"
    random_state: Annotated[int, Field(ge=0, lt=2**32)] | None = None
    decision: Literal["majority"] = "majority"
    commands: dict[GestureName, Literal["open", "close", "release", "none"]] = Field(
        default_factory=lambda: {"relaxed": "open", "fist": "none", "pinch": "close"})
    handover_release_on: GestureName = "pinch"

    @model_validator(mode="after")
    def _check(self) -> "GestureRecognitionSpec":
        if len(set(self.gestures)) != len(self.gestures):
            raise ValueError(f"gestures {self.gestures} repeats a name")
        for name in list(self.commands) + [self.handover_release_on]:
            if name not in self.gestures:
                raise ValueError(f"gesture {name!r} (in commands or handover_release_on) is not "
                                 f"one of gestures {self.gestures}")
        return self


# -- objects -------------------------------------------------------------------------------------


class ObjectSpec(Frozen):
    """An object handed to the subject or the hand. Sizes in millimetres."""

    shape: Literal["box", "cylinder", "sphere", "other"]
    size_mm: list[PositiveFloat] | None = None
    radius_mm: PositiveFloat | None = None
    weight_g: PositiveFloat | None = None
    material: str | None = None
    description: str = ""
    size_text: str | None = None
    diameter_mm: PositiveFloat | None = None
    grasp_type: Literal["grasp", "hook", "pinch"] | None = None
    target_grade: Annotated[int, Field(ge=1, le=6)] | None = None
    friction: PositiveFloat | None = None

    @model_validator(mode="after")
    def _dimensions(self) -> "ObjectSpec":
        if self.shape == "sphere" and self.radius_mm is None:
            raise ValueError("a sphere needs radius_mm")
        if self.shape in ("box", "cylinder") and (self.size_mm is None or len(self.size_mm) != 3):
            raise ValueError(f"a {self.shape} needs size_mm with 3 values (length, width, depth)")
        return self

    @property
    def grasp_width_mm(self) -> float:
        """Width across which a tripod grasp closes (smallest side, or the diameter)."""
        if self.radius_mm is not None:
            return 2.0 * self.radius_mm
        if self.diameter_mm is not None:
            return self.diameter_mm
        if self.size_mm:
            return min(self.size_mm)
        raise ValueError("object has no dimensions")


# -- trial kinds ---------------------------------------------------------------------------------


class InstructTrial(Frozen):
    """Show an instruction and wait for the experimenter to confirm."""

    kind: Literal["instruct"]
    text: str
    duration_s: PositiveFloat = 5.0


class RestTrial(Frozen):
    """The subject rests; the experimenter may end the rest early."""

    kind: Literal["rest"]
    duration_s: PositiveFloat
    text: str = "Rest."


class SynergyCalibrationTrial(Frozen):
    """Record open/close cycles and fit the synergy decoder (paper 002, II-D.1)."""

    kind: Literal["synergy-calibration"]
    instruction: str = "Open and close your hand fully, twice."
    cycles: PositiveInt = 2
    rest_s: PositiveFloat = 2.0
    open_s: PositiveFloat = 2.0
    close_s: PositiveFloat = 2.0


class TrackForceLevelsTrial(Frozen):
    """Grasp the object and regulate a fingertip force through a sequence of levels."""

    kind: Literal["track-force-levels"]
    levels_n: list[PositiveFloat] = Field(min_length=1)
    level_duration_s: PositiveFloat
    tolerance_n: PositiveFloat
    finger: Finger = "thumb"
    object: str | None = None
    grasp_timeout_s: PositiveFloat = 30.0
    release_timeout_s: PositiveFloat = 10.0


class ScreenGuidedCalibrationTrial(Frozen):
    """Prompt activation ramps of each movement on the screen, record EMG (and IMU) with the
    prompted levels, then fit the protocol's decoders (paper 004, IV-B)."""

    kind: Literal["screen-guided-calibration"]
    instruction: str = "Follow the bar: contract as strongly as it shows, then relax."
    repetitions: PositiveInt = 3
    ramp_s: PositiveFloat = 1.0
    hold_s: PositiveFloat = 2.0
    rest_s: PositiveFloat = 2.0
    forearm_angle_rad: float = Field(1.5707963267948966, ge=0, le=3.1415926535897931)
    fit: bool = True


class ReachTargetTrial(Frozen):
    """Move the cursor onto targets; a target is acquired after ``dwell_s`` of continuous
    overlap and fails after ``timeout_s`` (paper 004, V-A)."""

    kind: Literal["reach-target"]
    decoder: str | None = None
    distance: Annotated[float, Field(gt=0, le=1)] | None = None
    n_targets: PositiveInt = 16
    angles_rad: list[float] | None = None
    target_order: Literal["random", "fixed"] = "random"
    target_radius: Annotated[float, Field(gt=0, lt=1)] = 0.15
    dwell_s: PositiveFloat = 0.5
    timeout_s: PositiveFloat = 10.0
    rest_s: NonNegativeFloat = 4.0
    compensation: Literal["on", "off"] | None = None
    forearm_angle_rad: float | None = Field(None, ge=0, le=3.1415926535897931)


class HoldPostureTrial(Frozen):
    """Keep the cursor at the origin with the hand relaxed, without visual feedback."""

    kind: Literal["hold-posture"]
    decoder: str | None = None
    duration_s: PositiveFloat = 5.0
    compensation: Literal["on", "off"] | None = None
    forearm_angle_rad: float | None = Field(None, ge=0, le=3.1415926535897931)
    settle_s: NonNegativeFloat = 2.0


class EstimatorCalibrationTrial(Frozen):
    """Press an object with varying strength while EMG and FSR are recorded; pair them at the
    FSR rate and fit the force estimators (paper 000: 500 s, 900 pairs train, 100 hold-out)."""

    kind: Literal["estimator-calibration"]
    object: str | None = None
    duration_s: PositiveFloat = 500.0
    n_train: PositiveInt = 900
    n_holdout: PositiveInt = 100
    instruction: str = "Press the object from both sides, varying your strength."


class GraspEstimateTrial(Frozen):
    """Grasp and hold an object; the estimators run online next to the FSR."""

    kind: Literal["grasp-estimate"]
    phase: Literal["verification", "comparison"]
    object: str | None = None
    duration_s: PositiveFloat = 60.0


class ReferenceForceTrial(Frozen):
    """Measure the force needed to grasp an object: by FSR, or by EMG where contact is poor."""

    kind: Literal["reference-force"]
    object: str | None = None
    duration_s: PositiveFloat = 20.0
    source: Literal["fsr", "emg", "auto"] = "auto"
    poor_contact_ratio: Annotated[float, Field(gt=0, lt=1)] = 0.5


class AssistGraspTrial(Frozen):
    """Grasp with the glove closed; it supplies F_ref - F_EMG (assist as needed)."""

    kind: Literal["aan-grasp"]
    object: str | None = None
    duration_s: PositiveFloat = 60.0
    grasp: Literal["palmar", "pincer"] | None = None


class GestureCalibrationTrial(Frozen):
    """Training recording (paper 003, III): each gesture prompted ``repetitions`` times, the
    samples of each hold recorded with the gesture's label, ``ceil(test_fraction *
    repetitions)`` whole repetitions held out, the ELM fitted on the rest and saved with the
    session; train and test accuracy are reported."""

    kind: Literal["gesture-calibration"]
    instruction: str = "Make each gesture shown on the screen and hold it until it changes."
    repetitions: PositiveInt = 5
    settle_s: NonNegativeFloat = 1.5
    record_s: PositiveFloat = 3.0
    rest_s: NonNegativeFloat = 2.0
    test_fraction: Annotated[float, Field(ge=0, lt=1)] = 0.3


class GestureTrial(Frozen):
    """One prompted gesture: after ``settle_s`` the ELM classifies every sample of the
    ``hold_s`` window; the gesture with most votes is the trial's prediction (ties: the larger
    summed ELM score) and drives the gripper. ``handover``: the gripper holds an object for the
    subject to take, and recognising the protocol's ``handover_release_on`` gesture releases
    it."""

    kind: Literal["gesture"]
    gesture: GestureName | None = None
    settle_s: NonNegativeFloat = 1.5
    hold_s: PositiveFloat = 2.0
    rest_s: NonNegativeFloat = 1.0
    handover: bool = False


_USED_PATTERNS = [1, 2, 7, 9, 10, 15, 19, 24, 26, 27]


class MotionPatternCalibrationTrial(Frozen):
    """Record one group (repetition) of prompted hand motion patterns (paper 001, 4.1).

    For each pattern of ``patterns`` in order, the display shows the pattern (its number and
    the state of thumb, index and the other three fingers) for ``prepare_s``, then gives the
    go cue and ``record_s`` of EMG are recorded: relax, contract, hold (more than half of the
    recording), relax. ``group`` is the repetition number within the recording session (the
    paper's "group of Raw Data"); when it is not given, the block factor ``group`` supplies it.
    The recordings are saved with the session for the ``motion-pattern-svm`` step.
    """

    kind: Literal["motion-pattern-calibration"]
    group: PositiveInt | None = None
    patterns: list[Annotated[int, Field(ge=1, le=27)]] = Field(
        default_factory=lambda: list(_USED_PATTERNS), min_length=1)
    record_s: PositiveFloat = 5.0
    prepare_s: NonNegativeFloat = 2.0
    instruction: str = ("Relax; at the go signal perform the pattern shown, hold it, then "
                        "relax again.")

    @model_validator(mode="after")
    def _unique(self) -> "MotionPatternCalibrationTrial":
        if len(set(self.patterns)) != len(self.patterns):
            raise ValueError(f"patterns {self.patterns} repeats a pattern")
        return self


class MotionPatternSvmTrial(Frozen):
    """Fit the pattern SVMs on this recording session's groups and prove them (paper 001, 4.1).

    Clustering I (Threshold data, no relaxation) and II (Steady data, relaxation from the Raw
    data) of ``train_groups`` train one RBF SVM each (one-vs-one), C = 2^c and gamma = 2^g
    (V^-2) chosen by leave-one-group-out grid search over ``c_exponents`` x
    ``gamma_exponents``; the proof uses the Threshold data (III) and the Transient data (IV) of
    ``proof_group``, which no training step sees. ``search_max_samples`` and
    ``fit_max_samples`` default to ``models.patterns.SEARCH_MAX_SAMPLES`` and
    ``FIT_MAX_SAMPLES``. ``table6_session`` is the recording session (1-based, over the
    schedule) the report shows in the layout of the paper's Table 6 (the paper's is the 5th).
    """

    kind: Literal["motion-pattern-svm"]
    train_groups: list[PositiveInt] = Field(default_factory=lambda: [1, 2, 3, 4], min_length=2)
    proof_group: PositiveInt = 5
    threshold_v: PositiveFloat = 0.5
    transient_samples: Annotated[int, Field(ge=0)] = 25
    c_exponents: list[int] = Field(default_factory=lambda: list(range(2, 9)), min_length=1)
    gamma_exponents: list[int] = Field(default_factory=lambda: list(range(-4, 3)), min_length=1)
    search_max_samples: Annotated[int, Field(ge=20)] = _SEARCH_MAX_SAMPLES
    fit_max_samples: Annotated[int, Field(ge=20)] | None = _FIT_MAX_SAMPLES
    table6_session: PositiveInt = 5

    @model_validator(mode="after")
    def _groups(self) -> "MotionPatternSvmTrial":
        if len(set(self.train_groups)) != len(self.train_groups):
            raise ValueError(f"train_groups {self.train_groups} repeats a group")
        if self.proof_group in self.train_groups:
            raise ValueError(f"proof_group {self.proof_group} is also a training group "
                             f"{self.train_groups}; the proof must use data never trained on")
        return self


ESF_CONDITIONS = ("NESF", "WESF", "WVM")


class StimulationGradeSpec(Frozen):
    """One row of the grade table: stimulation frequency and duty cycle, and the band
    ``[force_low, force_high)`` of base-joint force it codes (``force_high`` omitted: open)."""

    grade: Annotated[int, Field(ge=1, le=6)]
    frequency_hz: Annotated[float, Field(gt=0, le=120)]
    duty: Annotated[float, Field(gt=0, le=0.3)]
    force_low: NonNegativeFloat
    force_high: PositiveFloat | None = None


class EsfSpec(Frozen):
    """The ESF grasp study's wiring and grade table (paper 001, Table 1).

    The subject closes the hand by contracting the flexor: while the envelope on
    ``flexor_channel`` of role ``emg`` exceeds ``flexor_threshold_v`` the closure force rises.
    Each motor's base-joint torque is coded by the grade whose band holds it (stimulation off
    below ``contact_torque_nm``: nothing touched).
    """

    hand: str = "hand"
    stimulator: str = "stimulator"
    vibration: str = "vibration"
    emg: str = "emg"
    display: str | None = "screen"
    flexor_channel: Annotated[int, Field(ge=0)] = 0
    flexor_threshold_v: PositiveFloat = 0.5
    contact_torque_nm: PositiveFloat = 0.01
    grades: list[StimulationGradeSpec] = Field(min_length=6, max_length=6)

    @model_validator(mode="after")
    def _table(self) -> "EsfSpec":
        for i, g in enumerate(self.grades):
            if g.grade != i + 1:
                raise ValueError(f"grades[{i}].grade is {g.grade}; grades must be listed 1 to 6 "
                                 "in order")
            last = i == len(self.grades) - 1
            if last and g.force_high is not None:
                raise ValueError(f"grades[{i}].force_high: the top grade's band is open (> "
                                 f"{g.force_low}); omit force_high")
            if not last and (g.force_high is None or g.force_high <= g.force_low):
                raise ValueError(f"grades[{i}].force_high must be above force_low "
                                 f"({g.force_low}); got {g.force_high}")
            if i and g.force_low != self.grades[i - 1].force_high:
                raise ValueError(f"grades[{i}].force_low is {g.force_low} but grade {i} ends at "
                                 f"{self.grades[i - 1].force_high}; bands must be contiguous")
        return self


class EsfGraspTrial(Frozen):
    """One grasp of one object under one condition (paper 001, section 4.2): preshape by the
    object's grasp type, close by flexor contraction, lift, hold, release. Success: lifted with
    no slip. ``slot_s`` paces the study: the grasp and the rest after it fill the slot
    (paper: 10 grasps an hour, a 360 s slot)."""

    kind: Literal["esf-grasp"]
    object: str | None = None
    condition: Literal["NESF", "WESF", "WVM"] | None = None
    slot_s: PositiveFloat = 360.0
    preshape_s: PositiveFloat = 1.0
    close_timeout_s: PositiveFloat = 8.0
    close_rate_per_s: PositiveFloat = 0.25
    max_closure: PositiveFloat = 1.2
    stop_after_s: PositiveFloat = 0.3
    lift_hold_s: PositiveFloat = 2.0
    release_s: PositiveFloat = 1.0
    slip_position_rad: PositiveFloat = 0.15

    @model_validator(mode="after")
    def _slot(self) -> "EsfGraspTrial":
        need = self.preshape_s + self.close_timeout_s + self.lift_hold_s + self.release_s + 1.0
        if self.slot_s < need:
            raise ValueError(f"slot_s ({self.slot_s:g}) is shorter than the longest grasp "
                             f"({need:g} s: preshape_s + close_timeout_s + lift_hold_s + "
                             "release_s + 1 s to take the object)")
        return self


TrialSpec = Annotated[
    Union[GestureCalibrationTrial, GestureTrial, InstructTrial, RestTrial, SynergyCalibrationTrial, TrackForceLevelsTrial,
          ScreenGuidedCalibrationTrial, ReachTargetTrial, HoldPostureTrial,
          EstimatorCalibrationTrial, GraspEstimateTrial, ReferenceForceTrial, AssistGraspTrial,
          MotionPatternCalibrationTrial, MotionPatternSvmTrial, EsfGraspTrial],
    Field(discriminator="kind"),
]
TRIAL_KINDS = ("gesture-calibration", "gesture", "instruct", "rest", "synergy-calibration", "track-force-levels",
               "screen-guided-calibration", "reach-target", "hold-posture",
               "estimator-calibration", "grasp-estimate", "reference-force", "aan-grasp",
               "motion-pattern-calibration", "motion-pattern-svm", "esf-grasp")


class Block(Frozen):
    """A block: the cells of its factors, each run ``repetitions`` times, in a given order."""

    id: Slug
    factors: dict[str, list[str | float | int]] = Field(default_factory=dict)
    order: Literal["fixed", "random", "latin-square", "permutation"] = "fixed"
    repetitions: PositiveInt = 1
    rest_after_s: NonNegativeFloat = 0.0
    rest_text: str = "Rest."
    trials: list[TrialSpec] = Field(min_length=1)

    @model_validator(mode="after")
    def _factors(self) -> "Block":
        for name, levels in self.factors.items():
            if len(levels) == 0:
                raise ValueError(f"factor '{name}' has no levels")
            if len(set(map(str, levels))) != len(levels):
                raise ValueError(f"factor '{name}' repeats a level: {levels}")
        return self


class AnovaSpec(Frozen):
    dv: str
    within: list[str] = Field(min_length=1, max_length=2)


class AnalysisSpec(Frozen):
    metrics: list[str] = Field(default_factory=list)
    alpha: Annotated[float, Field(gt=0, lt=1)] = 0.05
    sse_sample_rate_hz: PositiveFloat = 100.0
    anova: list[AnovaSpec] = Field(default_factory=list)


class Protocol(Frozen):
    """A whole protocol file."""

    protocol: ProtocolInfo
    roles: dict[str, RoleSpec] = Field(min_length=1)
    signal: dict[str, SignalSpec] = Field(default_factory=dict)
    decoder: SynergyDecoderSpec | None = None
    decoders: dict[str, CursorDecoderSpec] = Field(default_factory=dict)
    compensation: PostureCompensationSpec | None = None
    controller: SynergyVelocityControllerSpec | None = None
    estimator: ForceEstimatorSpec | None = None
    assist: AssistControllerSpec | None = None
    feedback: VibrotactileErrorFeedbackSpec | None = None
    gesture: GestureRecognitionSpec | None = None
    esf: EsfSpec | None = None
    objects: dict[str, ObjectSpec] = Field(default_factory=dict)
    blocks: list[Block] = Field(min_length=1)
    analysis: AnalysisSpec = Field(default_factory=AnalysisSpec)
