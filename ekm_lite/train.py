"""Multi-step training with the paper's curriculum, atomic checkpoints and resume.

The loss is the paper's: an L2 penalty on the head of the lifted state over an n-step open-loop
rollout, n raised from 10 to 25 during training, plus, for the Extended Koopman model, the two
cyclic-consistency terms and the out-of-bounds penalty of the control map, each reported on its
own. An optional latent consistency term (Lusch, Kutz & Brunton 2018) ties every rolled-out
lifted state z_k to the lift of the true history that ends at step k, so rollouts stay where the
lift puts them. :func:`objective` is the whole loss, terms and weights in one place;
:func:`train` is the loop around it. Adam with a cosine learning-rate decay; seeded, CPU by
default.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ekm_lite._threads import torch_threads
from ekm_lite.data import TrajectorySet, atomic_write, window_index
from ekm_lite.models import LiftedModel, make_model, model_from_state


@dataclass
class TrainConfig:
    """How to train.

    Attributes:
        steps: Adam steps.
        batch: windows per step.
        lr: peak learning rate (cosine decay to ``lr * lr_final``).
        warmup_steps: steps over which the learning rate rises linearly from ``lr /
            warmup_steps`` to ``lr`` before its decay begins (0: none). A fine-tune (``init``
            of :func:`train`) starts a fresh Adam whose first steps move every weight by about
            the learning rate; a warm-up lets its moment estimates settle first. (It did not
            stop the bounded-map model's fall at rollout 60: chapter 4.2.)
        rollout_start, rollout_end: the curriculum of rollout lengths (the paper: 10 -> 25),
            raised linearly over the first ``curriculum_frac`` of the steps.
        cycle_weight, bounds_weight: weights of the control map's terms (extended model).
        seed: seeds the initialization and the window sampling.
        device: "cpu" or "cuda".
        threads: torch CPU threads while :func:`train` runs (0: leave the count as it is);
            the count is restored when it returns.
        checkpoint_every: steps between atomic checkpoints (0: only at the end).
        polish_steps: extra steps after ``steps`` (extended model) at the final learning rate
            and the longest rollout, with the control map's terms weighted ``polish_weight``:
            they tighten invertibility and bounds once the dynamics have converged.
        consistency_weight: weight of the latent consistency term: the mean over k = 1..n and
            the n_z coordinates of (z_k (rolled out) - lift(true history ending at k))^2, that
            is ||.||^2 / n_z (0: off, the paper's loss).
        consistency_steps: how many of the k = 1..n enter that term, drawn at random each step
            (0: all of them; fewer costs fewer extra lifts).
        head_discount: the head error at rollout step k is weighted ``head_discount ** k``
            (the weights scaled to average 1 over k = 0..n), so that early steps count more; 1:
            every step alike (the paper's loss).
        output_weight: weight of the predicted outputs (the head's first ``n_out``
            quantities) in the head error against 1 for every other supervised quantity, the
            weights scaled to average 1 over the head; 1: every quantity alike. With a wide head
            (the quadruped's 35 observations) the predicted output is otherwise a small share
            of the loss.
        eval_every: steps between learning-curve evaluations (0: none); see :func:`train`.
        average_decay: decay of an exponential moving average of the weights
            (``torch.optim.swa_utils``), updated after every step (0: off). With it, the
            learning curve, the returned model and the checkpoint's ``"averaged"`` weights are
            the average: late in a run the weights jitter around a minimum, and the horizon
            with them.
    """

    steps: int = 10_000
    batch: int = 256
    lr: float = 1e-3
    lr_final: float = 0.02
    warmup_steps: int = 0
    rollout_start: int = 10
    rollout_end: int = 25
    curriculum_frac: float = 0.7
    cycle_weight: float = 1.0
    bounds_weight: float = 1.0
    grad_clip: float = 1.0
    seed: int = 0
    device: str = "cpu"
    threads: int = 0
    checkpoint_every: int = 500
    log_every: int = 100
    polish_steps: int = 0
    polish_weight: float = 100.0
    consistency_weight: float = 0.0
    consistency_steps: int = 0
    head_discount: float = 1.0
    output_weight: float = 1.0
    eval_every: int = 0
    average_decay: float = 0.0

    def __post_init__(self):
        if not self.output_weight > 0:
            raise ValueError(f"output_weight must be positive, got {self.output_weight}")
        if not 0 <= self.warmup_steps < max(1, self.steps):
            raise ValueError(f"warmup_steps must be in [0, steps), got {self.warmup_steps} "
                             f"for {self.steps} steps")

    @property
    def total_steps(self) -> int:
        return self.steps + self.polish_steps

    def rollout_length(self, step: int) -> int:
        """The curriculum: rollout length at a given step."""
        ramp = max(1, int(self.curriculum_frac * self.steps))
        frac = min(1.0, step / ramp)
        return int(round(self.rollout_start + frac * (self.rollout_end - self.rollout_start)))

    def learning_rate(self, step: int) -> float:
        if step >= self.steps:  # polishing
            return self.lr * self.lr_final
        if step < self.warmup_steps:  # linear warm-up, then the cosine from its end
            return self.lr * (step + 1) / self.warmup_steps
        step, span = step - self.warmup_steps, self.steps - self.warmup_steps
        cosine = 0.5 * (1 + math.cos(math.pi * min(1.0, step / max(1, span))))
        return self.lr * (self.lr_final + (1 - self.lr_final) * cosine)

    def weights(self, step: int) -> dict[str, float]:
        """The weight of every loss term at a given step (terms a model lacks are ignored)."""
        polishing = step >= self.steps
        w_map = self.polish_weight if polishing else self.cycle_weight
        w_bounds = self.polish_weight if polishing else self.bounds_weight
        return {"head": 1.0, "cycle_u": w_map, "cycle_v": w_map, "bounds": w_bounds,
                "consistency": self.consistency_weight}


@dataclass
class TrainResult:
    model: LiftedModel
    log: list[dict] = field(default_factory=list)
    curve: list[dict] = field(default_factory=list)  # evaluations during training
    wall_time: float = 0.0  # over all runs of a resumed training, where the checkpoint knew it
    wall_time_complete: bool = True  # False: resumed from a checkpoint without its wall time


class WindowSampler:
    """Random training windows from a :class:`.TrajectorySet`, as normalized-ready tensors."""

    def __init__(self, data: TrajectorySet, history: int, max_rollout: int, device: str,
                 generator: torch.Generator):
        self.y = torch.as_tensor(data.y, dtype=torch.float32, device=device)  # (C, L+1, n_y)
        self.u = torch.as_tensor(data.u, dtype=torch.float32, device=device)  # (C, L, n_u)
        self.head = torch.as_tensor(data.head, dtype=torch.float32, device=device)
        self.T, self.n_max = history, max_rollout
        self.generator = generator
        self.n_starts = data.u.shape[1] - history - max_rollout + 1
        if self.n_starts < 1:
            raise ValueError("trajectories too short for the history and the longest rollout")

    def sample(self, batch: int, n: int):
        """(y_hist (B,T+1,n_y), u_hist (B,T,n_u), u_future (B,n,n_u), head (B,n+1,n_head),
        y_future (B,n,n_y)): the observations after the history come last."""
        device = self.y.device  # indices drawn on the CPU generator, then moved
        c = torch.randint(self.y.shape[0], (batch,), generator=self.generator).to(device)
        s = torch.randint(self.n_starts, (batch,), generator=self.generator).to(device)
        T = self.T
        obs, ctl = window_index(s, T, n)  # (B, T+n+1), (B, T+n)
        y, u = self.y[c[:, None], obs], self.u[c[:, None], ctl]
        h = self.head[c[:, None], obs[:, T:]]  # (B, n+1): the head at T..T+n
        return y[:, : T + 1], u[:, :T], u[:, T:], h, y[:, T + 1:]


def losses(model: LiftedModel, batch, generator: torch.Generator | None = None,
           consistency_steps: int | None = None, head_discount: float = 1.0,
           output_weight: float = 1.0) -> dict[str, torch.Tensor]:
    """The training terms on one batch (normalized head units), each unweighted
    (:func:`objective` weights and sums them).

    Args:
        model: the model being trained.
        batch: ``(y_hist, u_hist, u_future, head, y_future)`` from :class:`WindowSampler`.
        generator: draws the control map's sample points and the consistency steps.
        consistency_steps: None leaves out the latent consistency term; 0 uses every k = 1..n;
            m > 0 uses m distinct k drawn at random.
        head_discount: weight ``head_discount ** k`` of the head error at step k (scaled to
            average 1); 1 weights every step alike.
        output_weight: weight of the head's first ``n_out`` quantities (the predicted outputs)
            against 1 for the others, scaled to average 1 over the head; 1 weights all alike.
    """
    y_hist, u_hist, u_future, head, y_future = batch
    z0 = model.lift(y_hist, u_hist)  # (B, n_z)
    z = torch.cat([z0[:, None], model.rollout_lifted(z0, u_future)], 1)  # (B, n+1, n_z)
    n_head = head.shape[-1]
    target = (head - model.head_mean) / model.head_scale  # (B, n+1, n_head)
    error = (z[..., :n_head] - target).pow(2)  # (B, n+1, n_head)
    if output_weight != 1.0:
        per_quantity = torch.ones(n_head, dtype=error.dtype, device=error.device)  # (n_head,)
        per_quantity[: model.config.n_out] = output_weight
        error = error * (per_quantity / per_quantity.mean())  # (B, n+1, n_head)
    if head_discount == 1.0:
        terms = {"head": error.mean()}
    else:
        by_step = error.mean((0, 2))  # (n+1,)
        weights = head_discount ** torch.arange(by_step.shape[0], dtype=by_step.dtype,
                                                device=by_step.device)  # (n+1,)
        terms = {"head": (weights * by_step).sum() / weights.sum()}
    if consistency_steps is not None:
        terms["consistency"] = latent_consistency(model, z, y_hist, u_hist, u_future, y_future,
                                                  consistency_steps, generator)
    if hasattr(model, "control_map"):
        observed = z.reshape(-1, z.shape[-1])
        pick = torch.randint(observed.shape[0], (z0.shape[0],), generator=generator).to(z.device)
        terms.update(model.control_map.losses(observed[pick].detach(), generator))
    return terms


def latent_consistency(model: LiftedModel, z: torch.Tensor, y_hist, u_hist, u_future, y_future,
                       n_steps: int = 0, generator: torch.Generator | None = None
                       ) -> torch.Tensor:
    """Mean squared z_k - lift(history ending at k) over steps k (all, or ``n_steps`` random)
    and the n_z coordinates: the mean of ``||.||^2 / n_z``.

    ``z`` (B, n+1, n_z) holds z_0 and the rolled-out z_1..z_n; the history that ends at step k
    is y_k..y_{T+k} with u_k..u_{T+k-1}, cut from the window's observations and controls.
    """
    T, n = model.history, u_future.shape[1]
    y_all = torch.cat([y_hist, y_future], 1)  # (B, T+n+1, n_y)
    u_all = torch.cat([u_hist, u_future], 1)  # (B, T+n, n_u)
    if n_steps and n_steps < n:
        k = torch.randperm(n, generator=generator)[:n_steps].to(z.device) + 1  # (m,)
    else:
        k = torch.arange(1, n + 1, device=z.device)  # (n,)
    y_k = y_all.unfold(1, T + 1, 1)[:, k]  # (B, m, n_y, T+1)
    B, m = y_k.shape[:2]
    u_k = u_all.unfold(1, T, 1)[:, k] if T else u_all.new_zeros(B, m, u_all.shape[-1], 0)
    lifted = model.lift(y_k.transpose(-1, -2).reshape(B * m, T + 1, -1),
                        u_k.transpose(-1, -2).reshape(B * m, T, -1))  # (B*m, n_z)
    return (z[:, k] - lifted.view(B, m, -1)).pow(2).mean()


def weighted_total(terms: dict[str, torch.Tensor], weights: dict[str, float]) -> torch.Tensor:
    """The training objective: the sum of the terms, each times its weight."""
    return sum(weights[name] * value for name, value in terms.items())


def objective(model: LiftedModel, batch, config: TrainConfig, step: int,
              generator: torch.Generator | None = None
              ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The loss :func:`train` minimizes at ``step``, and the terms it is made of.

    The whole loss reads here: the terms of :func:`losses` on ``batch`` (the head over the
    rollout; the latent consistency term when ``config.consistency_weight > 0``, over
    ``config.consistency_steps`` of the rollout steps; the control map's two cyclic terms and
    its bound term for the extended model), each times its weight at this step
    (:meth:`TrainConfig.weights`: ``cycle_weight`` and ``bounds_weight``, both
    ``polish_weight`` during the polish steps), summed by :func:`weighted_total`.

    Returns:
        ``(total, terms)``: the objective to minimize, and the unweighted terms (the log's).
    """
    consistency = config.consistency_steps if config.consistency_weight > 0 else None
    terms = losses(model, batch, generator, consistency, config.head_discount,
                   config.output_weight)
    return weighted_total(terms, config.weights(step)), terms


def save_checkpoint(path: Path, model: LiftedModel, optimizer, step: int, train: TrainConfig,
                    generator: torch.Generator, log: list, extra: dict | None = None,
                    wall_time: float | None = None, averaged=None) -> None:
    """Everything needed to resume, written atomically.

    ``averaged``: the run's ``AveragedModel`` (``TrainConfig.average_decay``), stored as
    ``"averaged"`` (its weights, in the format of ``"model"``) and ``"averaged_state"``.
    """
    state = {
        "kind": model.kind, "model_config": model.config.to_dict(), "train_config": asdict(train),
        "model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
        "generator": generator.get_state(), "log": log, "extra": extra or {},
        "wall_time": wall_time,
    }
    if averaged is not None:
        state["averaged"] = averaged.module.state_dict()
        state["averaged_state"] = averaged.state_dict()
    atomic_write(Path(path), lambda tmp: torch.save(state, tmp))


def delivered_weights(state: dict) -> dict:
    """The weights a checkpoint's run delivers: the average where it kept one, else the model's."""
    return state.get("averaged", state["model"])


def control_box(data: TrajectorySet) -> tuple[np.ndarray, np.ndarray]:
    """The box of controls a model is trained for: the system's own (+-``u_max`` in the data's
    parameters) where it declares one, else the smallest box around the training controls.

    With the system's box, a model trained on few steps still accepts every valid control
    (held-out windows included); the data's extremes fall short of it by chance.
    """
    u = data.u.reshape(-1, data.u.shape[-1])
    u_max = data.params.get("u_max")
    if u_max is not None:
        return np.full(u.shape[-1], -float(u_max)), np.full(u.shape[-1], float(u_max))
    return u.min(0), u.max(0)


def holds_model(state: dict, model: LiftedModel) -> bool:
    """Whether a checkpoint holds a model of this kind and config (fields added to the config
    after the checkpoint was written count with their defaults)."""
    if state["kind"] != model.kind:
        return False  # then the config is of the model's own class (a kind outside MODELS too)
    return type(model.config)(**state["model_config"]).to_dict() == model.config.to_dict()


def build_from_checkpoint(state: dict) -> LiftedModel:
    """A model of the checkpoint's kind and config, with its weights
    (:func:`ekm_lite.models.model_from_state`)."""
    return model_from_state(state["kind"], state["model_config"], delivered_weights(state))


def _prepared(model: LiftedModel | str, data: TrajectorySet, model_config: str
              ) -> tuple[LiftedModel, TrajectorySet]:
    """The model (built from its kind with the data's sizes) and the data cut to its head, with
    the model's normalization set from the data.

    The model's head may be any of the data's head columns, by name and in the model's order
    (the quadruped's data carry all 35 observations; a model may supervise some of them).
    """
    if isinstance(model, str):
        model = make_model(model, model_config, n_y=data.y.shape[-1], n_u=data.u.shape[-1],
                           head=data.head_names)
    missing = [name for name in model.config.head if name not in data.head_names]
    if missing:
        raise ValueError(f"model head {model.config.head}: {missing} not in the data's head "
                         f"{data.head_names}")
    columns = [data.head_names.index(name) for name in model.config.head]
    leading = columns == list(range(len(columns)))  # a view then, not a copy
    head = data.head[..., : len(columns)] if leading else data.head[..., columns]
    k = model.config.observed_head  # the lift copies y's first k columns into these
    if k and not np.array_equal(head[..., :k], data.y[..., :k]):
        raise ValueError(f"observed_head={k}: the head's first {k} quantities "
                         f"{model.config.head[:k]} are not the first {k} observations")
    data = TrajectorySet(data.y, data.u, head, model.config.head, data.params)
    model.set_normalization(data.y, *control_box(data), data.head)
    return model, data


def _bounds_its_map(state: dict, model: LiftedModel) -> bool:
    """Whether ``state`` holds ``model`` but with the autoencoder map where it has a bounded one."""
    if state["kind"] != "extended" or model.kind != "extended":
        return False
    wanted = model.config.to_dict()
    return (wanted["control_map"] != "autoencoder"  # one of the maps bounded by construction
            and state["model_config"].get("control_map", "autoencoder") == "autoencoder"
            and {**wanted, "control_map": "autoencoder"}
            == type(model.config)(**state["model_config"]).to_dict())


def _load_init(model: LiftedModel, init: str | Path, data: TrajectorySet, seed: int) -> dict:
    """Load the weights of a converged run's checkpoint; what ``extra["init"]`` records of it.

    A checkpoint of the same Extended model with the paper's autoencoder map may start a model
    with a bounded map ("bounded" or "bounded_cubic"): its map is swapped by
    :func:`ekm_lite.models.bounding.bound_control_map` (its scale read on, and for "bounded" the
    new map fitted on, 200,000 lifted training histories), and the swap is recorded under
    "bounded_map".
    """
    first = torch.load(init, map_location="cpu", weights_only=False)
    record = {}
    if _bounds_its_map(first, model):
        from ekm_lite.models.bounding import bound_control_map

        old = build_from_checkpoint(first)
        z = lifted_states(old, data, 200_000, np.random.default_rng(seed))  # (200000, n_z)
        bounded, record["bounded_map"] = bound_control_map(old, z, seed=seed,
                                                           kind=model.config.control_map)
        model.load_state_dict(bounded.state_dict())
    elif holds_model(first, model):
        model.load_state_dict(delivered_weights(first))
    else:
        raise ValueError(f"init checkpoint {init} holds another model ({first['kind']}, "
                         f"{first['model_config']})")
    return {"checkpoint": str(init), "step": first["step"], "wall_time": first.get("wall_time"),
            "command": first["extra"].get("command"), "train_config": first["train_config"],
            **record}


@dataclass
class _Run:
    """What a training run carries from checkpoint to checkpoint besides the weights."""

    extra: dict
    start: int = 0
    log: list[dict] = field(default_factory=list)
    curve: list[dict] = field(default_factory=list)
    earlier: float | None = 0.0  # wall time of earlier runs (None: a checkpoint without it)
    averaged_state: dict | None = None  # the weight average's state, where one was kept


def _resume(checkpoint: str | Path, model: LiftedModel, optimizer, generator: torch.Generator,
            device: str, extra: dict) -> _Run:
    """Load model, optimizer and sampler state from ``checkpoint``; the run it continues."""
    state = torch.load(checkpoint, map_location=device, weights_only=False)
    if not holds_model(state, model):
        raise ValueError(f"checkpoint {checkpoint} holds another model; delete it or pass "
                         "resume=False")
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    generator.set_state(state["generator"])
    return _Run(extra={**state["extra"], **extra}, start=state["step"], log=state["log"],
                curve=state["extra"].get("curve", []), earlier=state.get("wall_time"),
                averaged_state=state.get("averaged_state"))


class _Clock:
    """The training wall time: earlier runs' plus this one's, evaluations left out."""

    def __init__(self, earlier: float | None):
        self.earlier, self.began = earlier, time.perf_counter()

    def this_run(self) -> float:
        return time.perf_counter() - self.began

    def elapsed(self) -> float | None:
        """Over all runs; None where an earlier run's wall time is unknown."""
        return None if self.earlier is None else self.earlier + self.this_run()

    @contextmanager
    def paused(self):
        took = time.perf_counter()
        try:
            yield
        finally:
            self.began += time.perf_counter() - took


def _descend(model: LiftedModel, optimizer, total: torch.Tensor, grad_clip: float,
             step: int) -> None:
    """One clipped gradient step on the objective."""
    if not torch.isfinite(total):
        raise FloatingPointError(f"loss became {total.item()} at step {step}")
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
    optimizer.step()


def _evaluate(model: LiftedModel, evaluate, step: int, run: _Run, clock: _Clock) -> None:
    """A point of the learning curve (once per step), off the training clock."""
    if evaluate is None or any(point["step"] == step for point in run.curve):
        return
    with clock.paused():
        model.eval()
        with torch.no_grad():
            point = {"step": step, "wall_s": clock.elapsed(), **evaluate(model)}
        model.train()
    run.curve.append(point)
    run.extra["curve"] = run.curve


def _averaged(model: LiftedModel, config: TrainConfig, run: _Run):
    """The exponential moving average of the weights (None when ``average_decay`` is 0)."""
    if not config.average_decay:
        return None
    if not 0 < config.average_decay < 1:
        raise ValueError(f"average_decay must be in (0, 1), got {config.average_decay}")
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    averaged = AveragedModel(model, multi_avg_fn=get_ema_multi_avg_fn(config.average_decay),
                             use_buffers=True)
    if run.averaged_state is not None:
        averaged.load_state_dict(run.averaged_state)
    return averaged


def train(model: LiftedModel | str, data: TrajectorySet, config: TrainConfig | None = None,
          checkpoint: str | Path | None = None, resume: bool = True, progress: bool = True,
          model_config: str = "small", extra: dict | None = None,
          stop_at: int | None = None,
          evaluate: Callable[[LiftedModel], dict[str, float]] | None = None,
          init: str | Path | None = None) -> TrainResult:
    """Train a model on trajectories with the multi-step loss and the curriculum.

    Args:
        model: a model, or a kind ("koopman", "convex", "extended") built with
            ``model_config`` and the data's sizes after seeding torch with ``config.seed``.
            A model passed in keeps its initialization: seed torch before building it.
        data: training trajectories; the head columns the model supervises come first.
        config: the training configuration.
        checkpoint: path of the checkpoint to write every ``checkpoint_every`` steps and at
            the end; if it exists and ``resume`` is set, training continues from it.
        progress: show a tqdm bar with the running losses.
        extra: JSON-able metadata stored in the checkpoint (data parameters, the command).
        stop_at: stop (and checkpoint) after this step, as an interruption would; the same
            call without it resumes and finishes the schedule of ``config.steps``.
        init: a checkpoint of a converged run to start from (fine-tuning): its weights, not
            its optimizer or schedule. Its command, steps and wall time are kept in ``extra``
            under "init", so a card tells both stages. Ignored when resuming. An Extended
            model with a bounded ``control_map`` may start from the same model with the
            autoencoder map: the map is swapped first (:mod:`ekm_lite.models.bounding`).
        evaluate: called on the model (in eval mode, without gradients) every
            ``config.eval_every`` steps and at the end; its numbers, with the step and the
            training wall time so far, form the learning curve (``TrainResult.curve``).

    Example:
        >>> from ekm_lite.systems import DoubleWell
        >>> data = DoubleWell().dataset(n_steps=4_000, n_chains=4, cache=False, progress=False)
        >>> result = train("koopman", data, TrainConfig(steps=2, batch=8), progress=False)
        >>> len(result.log) > 0
        True
    """
    config = config or TrainConfig()
    with torch_threads(config.threads):
        torch.manual_seed(config.seed)
        model, data = _prepared(model, data, model_config)
        resuming = checkpoint is not None and resume and Path(checkpoint).exists()
        run = _Run(extra=dict(extra or {}))
        if init is not None and not resuming:
            run.extra["init"] = _load_init(model, init, data, config.seed)
        model.to(config.device)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        generator = torch.Generator().manual_seed(config.seed)
        if resuming:
            run = _resume(checkpoint, model, optimizer, generator, config.device, run.extra)
        sampler = WindowSampler(data, model.config.history, config.rollout_end, config.device,
                                generator)
        averaged = _averaged(model, config, run)
        delivered = model if averaged is None else averaged.module  # what is evaluated, returned
        model.train()
        clock = _Clock(run.earlier)
        end = config.total_steps if stop_at is None else min(stop_at, config.total_steps)
        if init is not None and not resuming and config.eval_every and evaluate is not None:
            _evaluate(delivered, evaluate, 0, run, clock)  # a fine-tune's curve starts at its init

        def save(step: int) -> None:
            save_checkpoint(checkpoint, model, optimizer, step, config, generator, run.log,
                            run.extra, clock.elapsed(), averaged)

        running: dict[str, float] = {}  # the terms summed since the last log entry
        bar = tqdm(range(run.start, end), initial=run.start, total=config.total_steps,
                   disable=not progress, desc=f"train {model.kind}", unit="step")
        for step in bar:
            for group in optimizer.param_groups:
                group["lr"] = config.learning_rate(step)
            n = config.rollout_length(step)
            batch = sampler.sample(config.batch, n)
            total, terms = objective(model, batch, config, step, generator)
            _descend(model, optimizer, total, config.grad_clip, step)
            if averaged is not None:
                averaged.update_parameters(model)
            for key, value in terms.items():
                running[key] = running.get(key, 0.0) + value.item()
            if (step + 1) % config.log_every == 0 or step + 1 == config.total_steps:
                count = (step % config.log_every) + 1
                entry = {"step": step + 1, "rollout": n, "lr": config.learning_rate(step),
                         **{k: v / count for k, v in running.items()}}
                run.log.append(entry)
                running = {}
                bar.set_postfix({k: f"{v:.2e}" for k, v in entry.items() if k not in ("step",)})
            if config.eval_every and (step + 1) % config.eval_every == 0:
                _evaluate(delivered, evaluate, step + 1, run, clock)
            if checkpoint is not None and config.checkpoint_every and \
                    (step + 1) % config.checkpoint_every == 0:
                save(step + 1)
        if end == config.total_steps:
            _evaluate(delivered, evaluate, end, run, clock)
        if checkpoint is not None:
            save(end)
        model.eval()
        delivered.eval()
        wall_time = clock.elapsed()
        return TrainResult(model=delivered, log=run.log, curve=run.curve,
                           wall_time=clock.this_run() if wall_time is None else wall_time,
                           wall_time_complete=wall_time is not None)


def control_map_errors(model, data: TrajectorySet, n: int = 4096, seed: int = 0,
                       per_state: int = 21) -> dict[str, float]:
    """Round-trip and bound errors of an extended model's control map, in % of the bound.

    Evaluated on the lifted states of ``n`` random observed histories, ``per_state`` controls
    each: for one control, a grid over [-1, 1]; for several, uniform random points of the whole
    box [-1, 1]^n_u (not its diagonal). Returns the worst-case and RMS round-trip errors
    ``|h^-1(h(u)) - u|`` and ``|h(h^-1(v)) - v|`` and the largest excursion of h(u) (and, for
    a bounded decoder, of h^-1(v)) outside [-1, 1]. The v side samples the whole v-box, or, for
    a map with a state-dependent image (``image(z)``), that image.
    """
    rng = np.random.default_rng(seed)
    n_u = model.config.n_u
    z = lifted_states(model, data, n, rng)  # (n, n_z)
    if n_u == 1:
        unit = np.tile(np.linspace(-1, 1, per_state), n)[:, None]  # (n * per_state, 1)
    else:
        unit = rng.uniform(-1, 1, (n * per_state, n_u))
    unit = torch.as_tensor(unit, dtype=torch.float32)
    with torch.no_grad():
        h = model.control_map
        zz = z.repeat_interleave(per_state, 0)  # (n * per_state, n_z)
        v = unit
        if hasattr(h, "image"):
            low, high = h.image(zz)
            v = low + (unit + 1) / 2 * (high - low)
        hu, hv = h.encode(zz, unit), h.decode(zz, v)
        err_u, err_v = (h.decode(zz, hu) - unit).abs(), (h.encode(zz, hv) - v).abs()
        out_u = torch.relu(hu.abs() - 1).max()
        # an unbounded decoder may leave the control box by design: only h(u) is checked then
        out_v = torch.relu(hv.abs() - 1).max() if h.bound_decoder else torch.zeros(())
    # normalized units: the bound is 1, so an error of 0.02 is 2% of the control bound
    return {"roundtrip_u_max_pct": 100 * float(err_u.max()),
            "roundtrip_u_rms_pct": 100 * float(err_u.pow(2).mean().sqrt()),
            "roundtrip_v_max_pct": 100 * float(err_v.max()),
            "roundtrip_v_rms_pct": 100 * float(err_v.pow(2).mean().sqrt()),
            "out_of_bounds_max_pct": 100 * float(torch.maximum(out_u, out_v))}


def lifted_states(model: LiftedModel, data: TrajectorySet, n: int,
                  rng: np.random.Generator) -> torch.Tensor:
    """The model's lift of ``n`` random observed histories of ``data``: (n, n_z), float32."""
    T = model.history
    c = rng.integers(data.y.shape[0], size=n)
    s = rng.integers(data.u.shape[1] - T, size=n)
    obs, ctl = window_index(s, T)  # the histories alone: (n, T+1), (n, T)
    y = torch.as_tensor(data.y[c[:, None], obs], dtype=torch.float32)
    u = torch.as_tensor(data.u[c[:, None], ctl], dtype=torch.float32)
    device = next(model.parameters()).device
    with torch.no_grad():
        return torch.cat([model.lift(y[i:i + 8192].to(device), u[i:i + 8192].to(device)).cpu()
                          for i in range(0, n, 8192)])
