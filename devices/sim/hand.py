"""A tendon-driven robotic hand closing on an object in a tripod grasp.

Each finger's joints follow their velocity references through a position servo (first-order
lag). Free fingers move with the servo; a finger in contact stops at the object's surface while
its reference keeps going, so the contact force is the servo stiffness times the reference's
penetration beyond the surface (as with the UB Hand's proportional motor control, eq. 1 of
paper 002). In a tripod grasp the object floats between the thumb and the index and middle
fingers, so it settles where the thumb force balances the sum of the other two.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from handlab.models.compiled import KERNELS as _KERNELS

__all__ = ["HandParams", "GraspObject", "SimHandModel", "FINGERS"]

FINGERS = ("thumb", "index", "middle", "ring", "little")

_means_of_three = _KERNELS.means_of_three if _KERNELS is not None else None
_closure_step = _KERNELS.hand_closure_step if _KERNELS is not None else None


@dataclass(frozen=True)
class HandParams:
    """Mechanical constants of the simulated hand.

    Attributes
    ----------
    joints_per_finger : int
    max_closure_rad : float
        Mean joint angle of a fully closed finger.
    open_aperture_mm : float
        Thumb-to-fingers distance of the open hand.
    servo_tau_s : float
        Time constant of a joint following its reference.
    stiffness_n_per_rad : tuple of float
        Servo stiffness at the fingertip per finger (thumb, index, middle, ring, little).
    """

    joints_per_finger: int = 3
    max_closure_rad: float = 1.5
    open_aperture_mm: float = 160.0
    servo_tau_s: float = 0.05
    stiffness_n_per_rad: tuple[float, ...] = (2.5, 1.4, 1.4, 1.0, 1.0)


@dataclass(frozen=True)
class GraspObject:
    """What the hand closes on: grasp width and, per finger, the contact normal."""

    name: str
    width_mm: float
    normals: tuple[tuple[float, float, float], ...]
    compliance: float = 1.0   # > 1: softer contact

    @classmethod
    def from_shape(cls, name: str, shape: str, width_mm: float) -> "GraspObject":
        """Contact normals by shape: flat faces push along z; curved ones tilt the force."""
        tilt = {"box": 0.05, "cylinder": 0.25, "sphere": 0.45}.get(shape, 0.2)
        normals = []
        for k in range(3):
            ang = (k - 1) * 0.8
            v = np.array([tilt * np.cos(ang), tilt * np.sin(ang), 1.0])
            normals.append(tuple(v / np.linalg.norm(v)))
        return cls(name, float(width_mm), tuple(normals))


class SimHandModel:
    """State and physics of the hand; advanced in steps of ``dt_s``.

    Finger closure ``q`` is the mean joint angle of a finger (rad); joint velocity references
    are averaged per finger. The state is kept in plain floats: with five fingers, scalar
    arithmetic is several times faster than numpy's per-call overhead.
    """

    def __init__(self, params: HandParams, dt_s: float) -> None:
        self.p = params
        self.dt = dt_s
        n = len(FINGERS)
        self.q = [0.0] * n            # measured closure per finger
        self.q_ref = [0.0] * n        # servo reference per finger
        self.qdot_ref = [0.0] * n
        self.force = [0.0] * n        # normal force per finger (N)
        self.obj: GraspObject | None = None
        self.held = False      # the experimenter is holding the object
        self.dropped = False   # the object fell out of the grasp
        self._q_contact = [math.inf] * n
        self._alpha = 1.0 - math.exp(-dt_s / params.servo_tau_s)
        self._k = [float(k) for k in params.stiffness_n_per_rad[:n]]
        self._normals = np.zeros((3, 3))

    def set_object(self, obj: GraspObject | None) -> None:
        """Hand an object to the hand (or take it away)."""
        self.obj = obj
        self.held = obj is not None
        self.dropped = False
        n = len(FINGERS)
        self._q_contact = [math.inf] * n
        if obj is None:
            self.force = [0.0] * n
            return
        frac = min(max(obj.width_mm / self.p.open_aperture_mm, 0.05), 0.95)
        qc = self.p.max_closure_rad * (1.0 - frac)
        # thumb, index and middle touch; ring and little close past the object
        for i, f in enumerate((1.0, 0.97, 1.03)):
            self._q_contact[i] = qc * f
        self._k = [k / obj.compliance for k in self.p.stiffness_n_per_rad[:n]]
        self._normals = np.asarray(obj.normals, dtype=float)

    def command(self, qdot_joint_rad_s: list[float]) -> None:
        """Joint velocity references, n_fingers * joints_per_finger floats (rad/s).

        Each finger follows the mean of its joints' references, kept between their smallest
        and largest: the rounding of a float sum can put the mean of three references at the
        velocity cap a bit above it (``(0.1 + 0.1 + 0.1) / 3`` is 0.10000000000000002), and a
        simulated hand must hold to the cap like a real one.
        """
        j = self.p.joints_per_finger
        v = qdot_joint_rad_s
        out = []
        if j == 3 and len(v) == 3 * len(FINGERS):
            if _means_of_three is not None and type(v) is list:
                self.qdot_ref = _means_of_three(v)   # the loop below, compiled
                return
            # the same values as the general loop below, with comparisons instead of calls
            it = iter(v)
            for a, b, c in zip(it, it, it):
                m = (a + b + c) / 3.0
                if m < a and m < b and m < c:
                    m = min(a, b, c)
                elif m > a and m > b and m > c:
                    m = max(a, b, c)
                out.append(m)
            self.qdot_ref = out
            return
        for i in range(0, len(FINGERS) * j, j):
            joints = v[i:i + j]
            lo, hi = min(joints), max(joints)
            m = (joints[0] + joints[1] + joints[2]) / 3.0 if j == 3 else sum(joints) / j
            out.append(lo if m < lo else (hi if m > hi else m))
        self.qdot_ref = out

    def step(self) -> None:
        qmax, dt, a = self.p.max_closure_rad, self.dt, self._alpha
        q, q_ref, qc = self.q, self.q_ref, self._q_contact
        if _closure_step is not None:
            _closure_step(q, q_ref, qc, self.qdot_ref, dt, qmax, a)   # the loop below, compiled
        else:
            for i, v in enumerate(self.qdot_ref):
                r = q_ref[i] + v * dt
                r = 0.0 if r < 0.0 else (qmax if r > qmax else r)
                q_ref[i] = r
                target = r if r < qc[i] else qc[i]
                q[i] += a * (target - q[i])
        force = self.force
        if self.obj is None:
            force[0] = force[1] = force[2] = 0.0
            return
        k0, k1, k2 = self._k[0], self._k[1], self._k[2]
        p0, p1, p2 = q_ref[0] - qc[0], q_ref[1] - qc[1], q_ref[2] - qc[2]
        if self.held:
            # the experimenter holds the object still: each finger presses on its own
            force[0], force[1], force[2] = max(k0 * p0, 0.0), max(k1 * p1, 0.0), max(k2 * p2, 0.0)
            return
        if p0 <= 0 or p1 <= 0 or p2 <= 0:
            force[0] = force[1] = force[2] = 0.0
            self.dropped = True
            return
        # object displacement x along the grasp axis (towards the fingers) balances the forces
        x = (k0 * p0 - k1 * p1 - k2 * p2) / (k0 + k1 + k2)
        force[0] = max(k0 * (p0 - x), 0.0)
        force[1] = max(k1 * (p1 + x), 0.0)
        force[2] = max(k2 * (p2 + x), 0.0)

    def joint_positions(self) -> np.ndarray:
        return np.repeat(np.asarray(self.q), self.p.joints_per_finger)

    def force_vectors(self) -> np.ndarray:
        """3-axis force per sensing finger (thumb, index, middle), shape (3, 3)."""
        f = self.force
        return self._normals * np.array(((f[0],), (f[1],), (f[2],)))
