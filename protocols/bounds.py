"""Upper bounds on the sizes and durations a protocol or a session script may ask for.

Every bound is checked when the file is loaded (``handlab validate`` and before a run), and a
value beyond it is refused with its key path and the bound. The bounds are generous for real
studies (the largest library protocol asks for 15,000 trials per subject, the longest rest is
half an hour); they exist so that a typo or a hostile file (``repetitions =
1180591620717411303424``, ``duration_s = 1e300``) is an error message, not a validation that
runs until the machine runs out of memory, or a run that fails hours later. They live here, in
one place, each with its reason; the schema's types (:mod:`handlab.protocols.schema.base`) and
the plan (:mod:`handlab.protocols.plan`) read them.

Non-finite numbers (``inf``, ``-inf``, ``nan``, which TOML allows) are refused everywhere, by
the schema's base model, whatever the bound.
"""

from __future__ import annotations

__all__ = ["MAX_FILE_BYTES", "MAX_PLAN_ENTRIES", "MAX_SUBJECTS", "MAX_REPETITIONS",
           "MAX_DURATION_S", "MAX_RATE_HZ", "MIN_RATE_HZ", "MAX_CONTROL_RATE_HZ",
           "MIN_CONTROL_RATE_HZ", "MAX_ITEMS", "MAX_CHANNELS",
           "MAX_FILTER_ORDER", "MAX_UNITS", "MAX_SAMPLES", "MAX_BAUDRATE", "MAX_INTEGER",
           "SEED_MAX", "MAX_PROBLEMS_SHOWN"]

#: Size of a protocol or session file (64 KiB). The library protocols are 3 to 8 kB of
#: hand-written TOML. Python's TOML parser reads dense tables and arrays at about 0.2 to 0.5
#: MB/s, so this bound keeps the parse of any file to a few tenths of a second.
MAX_FILE_BYTES = 65_536

#: Plan entries (trials and rests) of one session, all subjects together. The plan is held in
#: memory and every entry becomes a row of the store; the largest library study (the ESF grasp
#: sets, 15,000 grasps per subject) fits six subjects in one session.
MAX_PLAN_ENTRIES = 100_000

#: Subjects of one session script (and ``subjects_planned`` of a protocol). Studies in the
#: library plan 2 to 5 subjects; large cohorts are run as several sessions of one study.
MAX_SUBJECTS = 1_000

#: Repetitions of a block, of a calibration or of a training recording. The library's largest
#: is 500 (grasps per object); the plan bound above is checked on the product as well.
MAX_REPETITIONS = 10_000

#: Any one duration, in seconds (6 hours): a trial, a hold, a rest, a calibration phase, a
#: timeout, a window, a watchdog or connection timeout. A lab session lasts a few hours; a
#: single phase longer than that is a unit mistake (milliseconds written as seconds).
MAX_DURATION_S = 21_600.0

#: Sampling rates and filter frequencies (100 kHz). Surface-EMG amplifiers sample at up to a
#: few kHz (HD-EMG up to ~10 kHz), stimulator carriers run at about 1 kHz; buffers are sized
#: from rate x duration, so the bound keeps them finite.
MAX_RATE_HZ = 100_000.0

#: Lowest sampling rate or filter frequency (one sample in 1000 s): a smaller rate is a period
#: written as a rate.
MIN_RATE_HZ = 0.001

#: The control loop's rate (10 kHz). One tick runs the signal chain, the decoder, the
#: controller and the trial kind in Python; real loops run at 10 Hz to 1 kHz.
MAX_CONTROL_RATE_HZ = 10_000.0

#: Lowest control rate (1 Hz). Every tick brings the simulated world up to the tick's time, so
#: a tick a lifetime long never ends; no controller works at less than a tick a second.
MIN_CONTROL_RATE_HZ = 1.0

#: Entries of one list or table a person writes: force levels, targets and target angles,
#: objects, the levels of a factor, gestures, patterns, grades, blocks, the trials of a block,
#: the steps of a signal chain, channel labels.
MAX_ITEMS = 1_000

#: Channels of one input role (1024). HD-EMG grids have 64 to 256 electrodes, and several
#: grids rarely more than 512.
MAX_CHANNELS = 1_024

#: Order of an IIR filter step. Above about 16 a Butterworth design loses its numerical
#: precision; EMG chains use orders 2 to 8.
MAX_FILTER_ORDER = 16

#: Units of a model: synergies, hidden neurons, RBF centres, hidden-layer widths. Fitting cost
#: grows with them; the library uses 2 to 60.
MAX_UNITS = 10_000

#: A count of samples (a window, a training set, a hold-out set): ten million.
MAX_SAMPLES = 10_000_000

#: Baud rate of a serial binding (12 Mbaud, the fastest USB-serial bridges); the operating
#: system's serial driver refuses larger numbers with an overflow rather than a message.
MAX_BAUDRATE = 12_000_000

#: Largest integer value anywhere (a factor level, a limit): values are stored as SQLite
#: integers (signed 64-bit); a larger integer is taken as a float where a float is accepted.
MAX_INTEGER = 2**63 - 1

#: Largest seed: seeds are stored as SQLite integers (signed 64-bit).
SEED_MAX = MAX_INTEGER

#: Problems listed in one error message; the rest are counted.
MAX_PROBLEMS_SHOWN = 10
