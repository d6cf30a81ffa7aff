"""Robustness campaigns: many closed loops over random draws, in parallel, resumable.

:func:`campaign` runs ``n_runs`` closed loops of one controller variant on one
:class:`~lbnmpc.design.Design`. Run ``i`` draws *all* its randomness — the true θ, the
initial state, the additive disturbance sequence and the measurement-noise seed, in that
order — from ``np.random.SeedSequence(seed).spawn(n_runs)[i]``, and every worker rebuilds
the design from its serialized form, so a run's outcome depends only on ``(design,
settings, seed, i)``: identical whatever the backend (sequential, joblib/loky, Dask) and
the number of workers. Child ``i`` of a SeedSequence does not depend on how many children
are spawned, so a campaign can later be extended to more runs.

What is drawn (the premises of the tube guarantee, see DESIGN.md):

* θ uniformly in ``plant.theta_box`` (or by ``theta_sampler(rng, plant)``);
* the initial state uniformly in ``x_r(0) ± x0_spread``, clipped to X;
* an i.i.d. uniform additive disturbance in ``disturbance_scale ·`` :func:`extra_disturbance_box`,
  the part of W not used by the parametric error ``z(x,u)(θ − θ0)`` (W's margin plus the
  plant's D), so that the total one-step model error stays inside W;
* Gaussian measurement noise of ``noise_std`` (0 by default: noise on the measured state
  is *not* covered by the tube, whose initial error is zero).

W is bounded only over the region the design was told the loop visits (``W_region_x``), so
each record also checks the premises after the fact: ``model_error_outside_W`` counts
the steps whose realized model error ``x(k+1) − f(x(k), u(k))`` left W and
``steps_outside_W_region`` the states outside that region. A violation of X or U in a
run whose premises held would contradict the guarantee; one in a run where they failed
does not.

Incremental output: with ``out_dir``, each finished run is appended (and flushed) to
``out_dir/runs.jsonl`` by the calling process; ``out_dir/campaign.json`` records the seed,
the design's hash and the settings. Calling :func:`campaign` again with the same
``out_dir``, design, settings and seed skips the runs already in ``runs.jsonl`` (a killed
campaign resumes; a larger ``n_runs`` extends it).

Robustness of a long campaign:

* every option is checked (and the reference, the estimator and the controller built once
  in the calling process) *before* anything is written; ``campaign.json`` itself is only
  written with the first saved run, and a folder with no saved run (``runs.jsonl`` absent,
  empty or holding only failed runs) is free: a corrected rerun takes it over;
* ``out_dir/.lock`` (created with ``O_EXCL``, holding the pid, host and start time) keeps a
  second campaign out of the folder (:class:`CampaignLockedError`); a lock left by a
  process that no longer exists is taken over with a :class:`StaleLockWarning`;
* Ctrl-C stops the workers, closes ``runs.jsonl`` and releases the lock, then raises
  :class:`CampaignInterrupted` (a ``KeyboardInterrupt``) with the number of saved runs;
* a run that raises (in the controller, the simulation or ``theta_sampler``) or whose
  worker process dies is saved as a *failed* record (``"failed": true``, ``error_type``,
  ``error_message``, no metrics) and the campaign goes on; :func:`summarize` and the
  report list them, and the next call with the same ``out_dir`` retries them. Until the
  final report rewrites ``runs.jsonl`` (one line per run, sorted), a retried run has a
  failed line followed by its new one; the first successful line of an index counts;
* a write that fails (a full disk) stops the campaign with :class:`CampaignWriteError`;
  the lines already written stay valid and a rerun resumes from them.

Modules: :mod:`~lbnmpc.campaign.runner` (:func:`campaign`: the checks and the loop),
:mod:`~lbnmpc.campaign.worker` (one run, as a worker computes it),
:mod:`~lbnmpc.campaign.backends` (sequential, loky, Dask),
:mod:`~lbnmpc.campaign.store` (``runs.jsonl``, resume, the lock),
:mod:`~lbnmpc.campaign.report` (:func:`summarize`, :class:`CampaignResult`),
:mod:`~lbnmpc.campaign.records` (the record format) and
:mod:`~lbnmpc.campaign.errors`.
"""

from __future__ import annotations

from .backends import BACKENDS
from .errors import (
    BackendUnavailableError,
    CampaignInterrupted,
    CampaignLockedError,
    CampaignWriteError,
    FailedRunsWarning,
    StaleLockWarning,
)
from .records import TIMING_KEY
from .report import CampaignResult, summarize
from .runner import campaign
from .store import saved_runs
from .worker import (
    DISTURBANCES,
    ESTIMATORS,
    INTEGRATORS,
    SCENARIOS,
    extra_disturbance_box,
    run_one,
    uniform_theta,
)

__all__ = ["BACKENDS", "DISTURBANCES", "ESTIMATORS", "INTEGRATORS", "SCENARIOS",
           "TIMING_KEY", "BackendUnavailableError", "CampaignInterrupted",
           "CampaignLockedError", "CampaignResult", "CampaignWriteError",
           "FailedRunsWarning", "StaleLockWarning", "campaign", "extra_disturbance_box",
           "run_one", "saved_runs", "summarize", "uniform_theta"]
