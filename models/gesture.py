"""Gesture decisions of the smart-glove study (paper 003): the vote over a hold window and the
gripper command a recognised gesture sends. Pure functions, no I/O.

Decision rule
    The ELM classifies every sample of the hold window (the paper's ELM labels each incoming
    sample). The trial's gesture is the label with the most votes; a tie goes to the tied
    label with the larger summed ELM output score.

Gripper
    A recognised gesture sends the command the protocol maps it to (paper 003, V: relaxed ->
    open, pinch -> close; handlab maps the fist to no command). In a hand-over trial the
    gripper holds an object the subject is to take: recognising the hand-over gesture (the
    pinch that takes the object, paper Fig. 9) sends ``release``, and any other gesture sends
    nothing, so the object is never let go before the hand has it.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .errors import ModelError

__all__ = ["majority_vote", "gripper_command"]


def majority_vote(labels: np.ndarray, scores: np.ndarray, n_classes: int) -> tuple[int,
                                                                                   np.ndarray]:
    """The window's label by majority vote.

    Parameters
    ----------
    labels : ndarray of int, shape (n_samples,)
        Per-sample predicted label, 0 .. n_classes - 1.
    scores : ndarray, shape (n_samples, n_classes)
        Per-sample output scores (used only to break ties).
    n_classes : int

    Returns
    -------
    label : int
    votes : ndarray of int, shape (n_classes,)

    Raises
    ------
    ModelError
        No samples, a label outside 0 .. n_classes - 1, or scores of the wrong shape.
    """
    labels = np.asarray(labels, dtype=int)
    scores = np.asarray(scores, dtype=float)
    if labels.ndim != 1 or len(labels) == 0:
        raise ModelError(f"labels must be a non-empty 1-D array; got shape {labels.shape}")
    if labels.min() < 0 or labels.max() >= n_classes:
        raise ModelError(f"labels must lie in 0 .. {n_classes - 1}; got {labels.min()} .. "
                         f"{labels.max()}")
    if scores.shape != (len(labels), n_classes):
        raise ModelError(f"scores must have shape {(len(labels), n_classes)}; got "
                         f"{scores.shape}")
    votes = np.bincount(labels, minlength=n_classes)
    tied = np.flatnonzero(votes == votes.max())
    if len(tied) == 1:
        return int(tied[0]), votes
    total = scores.sum(axis=0)
    return int(tied[np.argmax(total[tied])]), votes


def gripper_command(gesture: str, commands: Mapping[str, str], *, handover: bool,
                    release_on: str) -> str:
    """The gripper command for a recognised ``gesture``: ``open``, ``close``, ``release`` or
    ``none``.

    Parameters
    ----------
    gesture : str
        Recognised gesture.
    commands : mapping
        Gesture -> command outside hand-overs (missing gestures: ``none``).
    handover : bool
        The gripper holds an object for the subject to take.
    release_on : str
        The gesture that takes the object in a hand-over.
    """
    if handover:
        return "release" if gesture == release_on else "none"
    return str(commands.get(gesture, "none"))
