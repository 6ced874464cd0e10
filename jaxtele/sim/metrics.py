"""Metrics of one closed-loop trial, from its ``jaxtele.sim.trial.TrialRecord``.

``compute(record, spec)`` is pure JAX on one record (T control steps); vmap it over trials.
``spec`` is the task's ``MetricSpec`` (``task.metric_spec``): the success condition and its hold
time, the phases, the condition names. Returns a flat dict of () arrays.

Time base: step k is at t_k = record.time[k] (= k dt); the quantities of step k (end-effector
position, belief, commands, conditions) are those seen or issued at t_k.

The valid window. The trial is done at the first step k_done where the success condition has held
continuously for ``hold_time``: it holds at steps k_done - h .. k_done with h = round(hold_time /
dt), i.e. over a span of h dt >= hold_time. Every metric is computed over steps 0..k_end with
k_end = k_done on success and T - 1 otherwise; steps after completion are masked out.
t_end = t[k_end].

Keys (all () arrays):
  success            bool, done within the horizon.
  completion_time    s, t[k_done] on success, else the horizon T dt (paper 001 records a timeout
                     as the timeout setting).
  path_length        m, sum of the end-effector's step distances |ee_{k+1} - ee_k| for k < k_end
                     (paper 001's "distance travelled").
  time_first_correct s, first t_k (k <= k_end) with argmax(probs_k) == true_goal_k; t_end if never.
  time_stable_correct s, first t_k from which the prediction stays correct up to k_end; t_end if
                     it is wrong at k_end (see final_correct).
  final_correct      bool, the prediction is correct at k_end.
  frac_correct       fraction of the valid steps with a correct prediction.
  time_assisted      s, dt * #valid steps with alpha > alpha_eps.
  time_wrong_assist  s, dt * #valid steps with alpha > alpha_eps and argmax(probs) != true goal
                     (the hard-selected assisted goal is a wrong one).
  mean_alpha         mean alpha over the valid steps.
  effort             m, path length of the operator's intended hand position (before device noise)
                     over the valid window: how much the operator moved.
  command_path       m, path length of the device output (operator command) over the window.
  correction_effort  m s, dt * sum |u_k| of the operator's visual correction (how much the
                     operator worked against the plan: offsets, lag, assistance).
  t_<condition>      s, first t_k (k <= k_end) at which the condition holds; t_end if never.
  reached_<condition> bool, the condition held at some valid step.
  phase_<name>       s, duration of the phase: t(end) - t(start), with start the first valid step
                     of the start condition ("start": step 0) and end the first step at or after
                     it of the end condition ("done": k_done). Censored at t_end when the end does
                     not come; 0 when the start does not come.
  phase_<name>_complete bool, both start and end occurred.

Soft surrogates (``soft(record, spec, temperature)``, for gradients): the success condition holds at
step k with probability c_k = sigmoid(margin_k / temperature) (``Task.margins``, metres); it has
held over the hold window with d_k = prod_{i = k-h}^{k} c_i (d_k = 0 for k < h, as in
``compute``); the trial is not yet done at k with
S_k = prod_{j <= k} (1 - d_j). Then

  soft_success          1 - S_{T-1}
  soft_completion_time  dt * sum_k S_k
  soft_path_length      sum_k S_k |ee_{k+1} - ee_k|

With hard c_k in {0, 1} these are exactly success, completion_time and path_length above (S_k is
1 before k_done and 0 from it on); as the temperature goes to 0 they tend to them.

Everything is masked arithmetic on fixed shapes: jit / vmap friendly, and no NaN (norms are
guarded at zero steps, so gradients of the continuous metrics stay finite).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from jaxtele.core.numerics import safe_norm

if TYPE_CHECKING:  # annotations only: the record's module imports this one
    from jaxtele.sim.position_loop import TrialRecord
    from jaxtele.sim.tasks import MetricSpec

__all__ = ["compute", "soft", "done_mask", "first_index", "RESERVED_EVENTS", "SOFT_KEYS"]

SOFT_KEYS = ("soft_success", "soft_completion_time", "soft_path_length")

RESERVED_EVENTS = ("start", "done")


def first_index(mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(index (), found ()) of the first True of mask (T,); index T - 1 when none."""
    T = mask.shape[0]
    found = jnp.any(mask)
    return jnp.where(found, jnp.argmax(mask), T - 1), found


def done_mask(condition: jax.Array, hold_steps: int | jax.Array) -> jax.Array:
    """(T,) bool: the condition (T,) has held at steps k - hold_steps .. k (all True).

    The run length r_k of True values ending at k is k - (the last False index <= k); done when
    r_k >= hold_steps + 1.
    """
    T = condition.shape[0]
    k = jnp.arange(T)
    last_false = jax.lax.cummax(jnp.where(condition, -1, k))
    return condition & (k - last_false >= hold_steps + 1)


def _path(x, valid_step):
    """Sum of |x_{k+1} - x_k| over steps with valid_step[k] (k < T - 1). x: (T, 3)."""
    d = jax.vmap(safe_norm)(x[1:] - x[:-1])
    return jnp.sum(jnp.where(valid_step, d, 0.0))


def compute(record: TrialRecord, spec: MetricSpec, *, alpha_eps: float = 0.0) -> dict[str, jax.Array]:
    """Metrics of one trial record (see the module docstring). spec: ``tasks.MetricSpec``."""
    t = record.time
    T = t.shape[0]
    dt = jnp.asarray(record.dt, t.dtype)
    k = jnp.arange(T)
    conds = record.conditions
    if spec.success_condition not in conds:
        raise ValueError(
            f"spec.success_condition: {spec.success_condition!r} is not a condition of the record ({sorted(conds)})"
        )
    hold_steps = jnp.round(spec.hold_time / dt).astype(jnp.int32)
    done = done_mask(conds[spec.success_condition], hold_steps)
    k_done, success = first_index(done)
    k_end = jnp.where(success, k_done, T - 1)
    valid = k <= k_end
    n_valid = (k_end + 1).astype(t.dtype)
    t_end = t[k_end]

    out = {
        "success": success,
        "completion_time": jnp.where(success, t[k_done], T * dt),
        "path_length": _path(record.ee, k[:-1] < k_end),
    }

    predicted = jnp.argmax(record.probs, axis=-1)
    correct = predicted == record.true_goal
    k_first, any_correct = first_index(correct & valid)
    wrong_valid = (~correct) & valid
    last_wrong = jnp.max(jnp.where(wrong_valid, k, -1))
    final_correct = correct[k_end]
    k_stable = jnp.minimum(last_wrong + 1, T - 1)
    out.update(
        time_first_correct=jnp.where(any_correct, t[k_first], t_end),
        time_stable_correct=jnp.where(final_correct, t[k_stable], t_end),
        final_correct=final_correct,
        frac_correct=jnp.sum(correct & valid) / n_valid,
    )

    assisted = (record.alpha > alpha_eps) & valid
    out.update(
        time_assisted=dt * jnp.sum(assisted),
        time_wrong_assist=dt * jnp.sum(assisted & ~correct),
        mean_alpha=jnp.sum(jnp.where(valid, record.alpha, 0.0)) / n_valid,
        effort=_path(record.hand, k[:-1] < k_end),
        command_path=_path(record.operator_cmd, k[:-1] < k_end),
        correction_effort=dt * jnp.sum(jnp.where(valid, jax.vmap(safe_norm)(record.correction), 0.0)),
    )

    first = {}
    for name in spec.condition_names:
        if name in RESERVED_EVENTS:
            raise ValueError(f"spec.condition_names: {name!r} is reserved ({RESERVED_EVENTS})")
        idx, found = first_index(conds[name] & valid)
        first[name] = (idx, found)
        out[f"t_{name}"] = jnp.where(found, t[idx], t_end)
        out[f"reached_{name}"] = found

    for name, start, end in spec.phases:
        if start == "start":
            k_s, s_found = jnp.zeros((), jnp.int32), jnp.array(True)
        elif start in conds:
            k_s, s_found = first_index(conds[start] & valid)
        else:
            raise ValueError(f"spec.phases: phase {name!r} starts at unknown event {start!r}")
        if end == "done":
            e_mask = done & valid
        elif end in conds:
            e_mask = conds[end] & valid
        else:
            raise ValueError(f"spec.phases: phase {name!r} ends at unknown event {end!r}")
        k_e, e_found = first_index(e_mask & (k >= k_s))
        complete = s_found & e_found
        duration = jnp.where(complete, t[k_e] - t[k_s], jnp.where(s_found, t_end - t[k_s], 0.0))
        out[f"phase_{name}"] = duration
        out[f"phase_{name}_complete"] = complete
    return out


_LOG_FLOOR = -30.0  # exp(-30) ~ 1e-13: a step that far outside counts as 0, and cumsums stay precise


def soft(record: TrialRecord, spec: MetricSpec, *, temperature: float = 0.005) -> dict[str, jax.Array]:
    """Smooth surrogates of success, completion_time and path_length (see the module docstring).

    record: a TrialRecord with ``margins``; spec: ``tasks.MetricSpec``; temperature: m, the
    sigmoid's width on the success margin. Returns {key: ()} for ``SOFT_KEYS``; differentiable in
    everything that moves the end effector.
    """
    if record.margins is None or spec.success_condition not in record.margins:
        raise ValueError(
            f"record.margins: expected the margin of {spec.success_condition!r} "
            "(records of jaxtele.sim.trial carry them)"
        )
    t = record.time
    T = t.shape[0]
    dt = jnp.asarray(record.dt, t.dtype)
    margin = record.margins[spec.success_condition]
    log_c = jnp.maximum(jax.nn.log_sigmoid(margin / temperature), _LOG_FLOOR)
    hold_steps = jnp.round(spec.hold_time / dt).astype(jnp.int32)
    cum = jnp.concatenate([jnp.zeros((1,), log_c.dtype), jnp.cumsum(log_c)])  # cum[k] = sum_{i<k}
    k = jnp.arange(T)
    start = k - hold_steps
    log_d = cum[k + 1] - cum[jnp.maximum(start, 0)]
    log_d = jnp.where(start >= 0, log_d, _LOG_FLOOR * (hold_steps + 1).astype(log_c.dtype))
    # log(1 - d) with d = exp(log_d) <= 1, floored so that a certain completion stays finite
    log_not_done = jnp.log(jnp.maximum(-jnp.expm1(jnp.minimum(log_d, 0.0)), jnp.exp(_LOG_FLOOR)))
    survive = jnp.exp(jnp.cumsum(log_not_done))  # S_k
    steps = jax.vmap(safe_norm)(record.ee[1:] - record.ee[:-1])
    return {
        "soft_success": 1.0 - survive[-1],
        "soft_completion_time": dt * jnp.sum(survive),
        "soft_path_length": jnp.sum(survive[:-1] * steps),
    }
