"""Emergency stop: SIGINT (Ctrl-C) during a trial makes every actuator safe, keeps the trial
as aborted with everything it recorded, and the session can be resumed."""

from __future__ import annotations

import signal
import subprocess
import threading
import sys
import time
from pathlib import Path

import pytest

from handlab.sessions.prompts import AutoPrompter
from handlab.sessions.runner import run_session
from handlab.sessions.store import StoreReader


class _StopOnLetGo(AutoPrompter):
    """The experimenter presses Ctrl-C when asked to let go of the first object."""

    def prompt(self, t_s, text, *, action=None, choices=("ok",), **data):
        answer = super().prompt(t_s, text, action=action, choices=choices, **data)
        if action == "let-go":
            raise KeyboardInterrupt
        return answer


def test_interrupt_makes_actuators_safe_and_keeps_the_attempt(tmp_path: Path,
                                                               short_session) -> None:
    session = short_session.write(tmp_path)
    store = tmp_path / "s.sqlite"
    rigs = []

    def factory(rig):
        rigs.append(rig)
        return _StopOnLetGo(rig)

    with pytest.raises(KeyboardInterrupt):
        run_session(session, store_path=store, prompter_factory=factory)
    rig = rigs[0]
    assert rig.devices["vibration"].commands[-1] == 0.0           # vibration off
    assert rig.holder.world.hand.qdot_ref == [0.0] * 5            # every joint stopped
    with StoreReader(store) as r:
        attempts = r.attempts()
        aborted = [a for a in attempts if a["status"] == "aborted"]
        assert [a["kind"] for a in aborted] == ["track-force-levels"]
        assert aborted[0]["outcome"]["reason"] == "emergency stop (SIGINT)"
        assert "fingertip_force" in r.stream_names(aborted[0]["id"])   # nothing recorded lost
        kinds = [e["kind"] for e in r.events(aborted[0]["id"])]
        assert "emergency-stop" in kinds
        assert r.sessions()[0]["status"] == "interrupted"
    summary = run_session(session, store_path=store, resume=True)
    assert summary.completed == summary.planned
    with StoreReader(store) as r:
        assert r.sessions()[0]["status"] == "completed"


def test_ctrl_c_on_the_command_line_exits_130(tmp_path: Path, short_session) -> None:
    session = short_session.write(tmp_path)
    store = tmp_path / "s.sqlite"
    proc = subprocess.Popen([sys.executable, "-m", "handlab.cli", "run", str(session),
                             "--store", str(store), "-q"], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if store.exists():
            try:
                with StoreReader(store) as r:
                    if any(a["kind"] == "track-force-levels" and a["status"] == "running"
                           for a in r.attempts()):
                        break
            except Exception:  # the schema may not be written yet
                pass
        assert proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "emergency stop: actuators were put in their safe state" in err.decode()
    assert "Traceback" not in err.decode()
    with StoreReader(store) as r:
        assert any(a["status"] == "aborted" and a["outcome"]["reason"] ==
                   "emergency stop (SIGINT)" for a in r.attempts())


class _ConsoleKeyOnLetGo(AutoPrompter):
    """The experimenter types the stop key while the subject holds the first object, then
    chooses to retry the trial."""

    def __init__(self, rig):
        super().__init__(rig)
        self.stops: list[str] = []

    def prompt(self, t_s, text, *, action=None, choices=("ok",), **data):
        answer = super().prompt(t_s, text, action=action, choices=choices, **data)
        if action == "let-go" and not self.stops:
            self.rig.estop.request("console key")      # as the console reader thread does
        return answer

    def decide_after_stop(self, t_s, entry, reason):
        self.stops.append(reason)
        return "retry"


def test_stop_inside_a_trial_ends_it_within_one_tick_and_retry_continues(tmp_path: Path,
                                                                          short_session) -> None:
    session = short_session.write(tmp_path)
    store = tmp_path / "s.sqlite"
    prompters = []

    def factory(rig):
        prompters.append(_ConsoleKeyOnLetGo(rig))
        return prompters[0]

    summary = run_session(session, store_path=store, prompter_factory=factory)
    assert prompters[0].stops == ["emergency stop (console key)"]
    assert summary.completed == summary.planned and summary.skipped == 0
    with StoreReader(store) as r:
        aborted = [a for a in r.attempts() if a["status"] == "aborted"]
        assert len(aborted) == 1 and aborted[0]["outcome"]["reason"] == \
            "emergency stop (console key)"
        stop_t = next(e["t_s"] for e in r.events(aborted[0]["id"])
                      if e["kind"] == "emergency-stop")
        let_go_t = next(e["t_s"] for e in r.events(aborted[0]["id"])
                        if e["kind"] == "prompt" and e["data"]["action"] == "let-go")
        assert 0 <= stop_t - let_go_t <= 1 / 100 + 1e-9          # within one 10 ms tick
        force = r.stream(aborted[0]["id"], "fingertip_force")
        assert force.t_s[-1] <= stop_t + 1e-9                   # kept up to the stop
        retried = [a for a in r.attempts() if a["plan_index"] == aborted[0]["plan_index"]]
        assert [a["status"] for a in retried] == ["aborted", "completed"]
        decisions = [e["text"] for e in r.events() if e["kind"] == "decision"]
        assert "after the emergency stop: retry" in decisions


def test_console_key_outside_a_loop_stops_at_once(tmp_path: Path) -> None:
    import os as _os

    from handlab.protocols.context import EmergencyStopped
    from handlab.sessions.estop import EmergencyStop
    from handlab.sessions.prompts import ConsolePrompter

    made_safe = []

    class _Rig:
        estop = EmergencyStop(lambda: made_safe.append(time.monotonic()))

    rfd, wfd = _os.pipe()
    prompter = ConsolePrompter(_Rig(), stream=_os.fdopen(rfd))
    with _Rig.estop.armed(), pytest.raises(EmergencyStopped) as info:
        _os.write(wfd, b"e\n")
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            time.sleep(0.005)
    assert info.value.source == "console key" and len(made_safe) == 1
    # a line typed while no question is pending is not an answer to the next question
    _Rig.estop.clear()
    _os.write(wfd, b"skip\n")
    deadline = time.monotonic() + 5
    while prompter._lines.qsize() == 0 and time.monotonic() < deadline:
        time.sleep(0.005)                     # the reader has taken the line, unasked
    assert prompter._lines.qsize() == 1
    answers = []
    asker = threading.Thread(target=lambda: answers.append(
        prompter.decide_after_stop(0.0, None, "emergency stop (console key)")))
    asker.start()
    deadline = time.monotonic() + 5
    while not prompter._asking.is_set() and time.monotonic() < deadline:
        time.sleep(0.005)
    _os.write(wfd, b"stop\n")
    asker.join(5)
    assert not asker.is_alive()
    _os.close(wfd)
    assert answers == ["stop"]


def test_a_stop_inside_a_drivers_lock_does_not_deadlock_and_latches_commands() -> None:
    """The main thread may hold a driver's lock when the signal lands: the stop must not make
    the actuators safe on that thread (it would wait for itself), and from the stop on no
    command reaches an actuator until the experimenter has decided."""
    from handlab.devices.safety import GloveLimits
    from handlab.devices.sim.drivers import SimGlove, WorldHolder
    from handlab.sessions.estop import EmergencyStop

    link = threading.Lock()                   # as a serial transport's queue lock
    glove = SimGlove("glove", WorldHolder(), ["thumb", "index", "middle"], GloveLimits())
    written = []
    glove._write_forces = lambda f: written.append(list(f))

    def safe_state():
        with link:
            glove.safe_state()

    def block(flag):
        glove.commands_blocked = flag

    estop = EmergencyStop(safe_state, block)
    glove.command_forces([3.0, 3.0, 3.0])
    with link:                                # the stop lands while the lock is held
        done = threading.Event()
        t = threading.Thread(target=lambda: (estop.trigger("SIGINT"), done.set()))
        t.start()
        assert done.wait(2.0), "trigger must not wait for the driver's lock"
        # the rest of the tick: a raise is refused, a lowering command still goes through
        assert glove.command_forces([5.0, 5.0, 5.0]) == [3.0, 3.0, 3.0]
        assert glove.command_forces([1.0, 1.0, 1.0]) == [1.0, 1.0, 1.0]
    estop.wait_safe(2.0)
    assert written == [[3.0, 3.0, 3.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]]
    assert glove.blocked_commands == 1
    estop.clear()                             # the experimenter decided: commands flow again
    assert glove.command_forces([2.0, 2.0, 2.0]) == [2.0, 2.0, 2.0]
