"""Multi-step training with the paper's curriculum: :class:`TrainConfig` and one flat loop.

Adam with a cosine learning-rate decay on the terms of ``ekm_lite.loss.multistep_loss``,
the rollout length raised over the run (the paper: 10 -> 25). Seeded; CPU by default
(``device="auto"`` takes a GPU where torch sees one). Checkpoints are atomic and a run resumes
from its checkpoint (:mod:`ekm_lite.checkpoint`). A step whose loss or gradient is not finite
is skipped and the learning rate halved from then on; the run stops only after
:data:`_MAX_NONFINITE_IN_A_ROW` such steps in a row. Skipped steps are counted in the result.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ekm_lite._threads import torch_threads
from ekm_lite.checkpoint import _load_init, _resume, _save_checkpoint
from ekm_lite.data import TrajectorySet
from ekm_lite.loss import WindowSampler, multistep_loss
from ekm_lite.models import LiftedModel, make_model

#: Non-finite steps in a row after which training stops with ``FloatingPointError``.
_MAX_NONFINITE_IN_A_ROW = 20


def _help(text: str) -> dict:
    return {"help": text}


@dataclass
class TrainConfig:
    """How to train. Every field is checked when the config is made (``ValueError`` names it).

    The command line's ``ekm-lite train`` flags are these fields (``--consistency-weight``
    for ``consistency_weight``; ``--rollout START END`` for the two rollout fields).
    """

    steps: int = field(default=10_000, metadata=_help("Adam steps (0: only the init's map "
                                                      "swap)"))
    batch: int = field(default=256, metadata=_help("windows per step"))
    lr: float = field(default=1e-3, metadata=_help("peak learning rate"))
    lr_final: float = field(default=0.02, metadata=_help(
        "the cosine decay ends at lr * lr_final"))
    rollout_start: int = field(default=10, metadata=_help("first rollout length"))
    rollout_end: int = field(default=25, metadata=_help("last rollout length"))
    curriculum_frac: float = field(default=0.7, metadata=_help(
        "share of the steps over which the rollout length rises"))
    cycle_weight: float = field(default=1.0, metadata=_help(
        "weight of the control map's two cyclic terms (extended)"))
    bounds_weight: float = field(default=1.0, metadata=_help(
        "weight of the control map's out-of-bounds term (extended)"))
    consistency_weight: float = field(default=0.0, metadata=_help(
        "weight of the latent consistency term (0: the paper's loss)"))
    consistency_steps: int = field(default=0, metadata=_help(
        "rollout steps in that term, drawn at random each step (0: all)"))
    output_weight: float = field(default=1.0, metadata=_help(
        "weight of the predicted outputs in the head error against 1 for the other "
        "supervised quantities"))
    grad_clip: float = field(default=1.0, metadata=_help("gradient norm clip"))
    seed: int = field(default=0, metadata=_help("seeds the initialization and the windows"))
    device: str = field(default="cpu", metadata=_help("cpu, cuda or auto (cuda if present)"))
    threads: int = field(default=0, metadata=_help(
        "torch CPU threads while training (0: leave the count as it is)"))
    checkpoint_every: int = field(default=500, metadata=_help(
        "steps between checkpoints (0: only at the end)"))
    log_every: int = field(default=100, metadata=_help("steps between log entries"))
    eval_every: int = field(default=0, metadata=_help(
        "steps between learning-curve points (0: none)"))

    def __post_init__(self):
        positive = ("batch", "lr", "lr_final", "rollout_start", "grad_clip", "output_weight",
                    "log_every")
        at_least_zero = ("steps", "cycle_weight", "bounds_weight", "consistency_weight",
                         "consistency_steps", "seed", "threads", "checkpoint_every",
                         "eval_every")
        for name in positive + at_least_zero:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float) or \
                    not math.isfinite(value):
                raise ValueError(f"{name}: must be a finite number, got {value!r}")
            if name in positive and not value > 0:
                raise ValueError(f"{name}: must be positive, got {value}")
            if name in at_least_zero and value < 0:
                raise ValueError(f"{name}: must be >= 0, got {value}")
        if self.rollout_end < self.rollout_start:
            raise ValueError(f"rollout_end: the rollout must not shrink ({self.rollout_start} "
                             f"-> {self.rollout_end})")
        if not 0 < self.lr_final <= 1:
            raise ValueError(f"lr_final: must be in (0, 1], got {self.lr_final}")
        if not 0 <= self.curriculum_frac <= 1:
            raise ValueError(f"curriculum_frac: must be in [0, 1], got {self.curriculum_frac}")
        if self.device != "auto" and self.device.split(":")[0] not in ("cpu", "cuda"):
            raise ValueError(f"device: must be cpu, cuda, cuda:N or auto, got {self.device!r}")

    @classmethod
    def from_dict(cls, values: dict) -> TrainConfig:
        """A config from stored fields; unknown keys are an error that names them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown TrainConfig fields {unknown}; known: {sorted(known)}")
        return cls(**values)

    def rollout_length(self, step: int) -> int:
        """The curriculum: rollout length at a given step."""
        ramp = max(1, int(self.curriculum_frac * self.steps))
        frac = min(1.0, step / ramp)
        return int(round(self.rollout_start + frac * (self.rollout_end - self.rollout_start)))

    def learning_rate(self, step: int) -> float:
        """The cosine decay from ``lr`` to ``lr * lr_final`` over the steps."""
        cosine = 0.5 * (1 + math.cos(math.pi * min(1.0, step / max(1, self.steps))))
        return self.lr * (self.lr_final + (1 - self.lr_final) * cosine)

    def weight(self, term: str) -> float:
        """The weight of one term of ``multistep_loss`` in the objective."""
        return {"head": 1.0, "cycle_u": self.cycle_weight, "cycle_v": self.cycle_weight,
                "bounds": self.bounds_weight, "consistency": self.consistency_weight}[term]

    def resolved_device(self) -> str:
        """The device training runs on: ``auto`` is cuda where torch sees a GPU, else cpu."""
        if self.device == "auto":
            return "cuda" if torch.cuda.is_available() else "cpu"
        return self.device


@dataclass
class TrainResult:
    """What :func:`ekm_lite.train` returns: the model and how it was made."""

    model: LiftedModel
    config: TrainConfig | None = None  # the configuration it was trained with
    log: list[dict] = field(default_factory=list)
    curve: list[dict] = field(default_factory=list)  # evaluations during training
    wall_time: float = 0.0  # over all runs of a resumed training, where the checkpoint knew it
    wall_time_complete: bool = True  # False: resumed from a checkpoint without its wall time
    nonfinite_steps: int = 0  # steps skipped for a non-finite loss or gradient
    device: str = "cpu"


def _prepared(model: LiftedModel | str, data: TrajectorySet) -> tuple[LiftedModel, TrajectorySet]:
    """The model (built from its kind with the data's sizes) and the data cut to its head, with
    the model's normalization set from the data (the head columns picked by name)."""
    if isinstance(model, str):
        model = make_model(model, "small", n_y=data.y.shape[-1], n_u=data.u.shape[-1],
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
    model.set_normalization(data.y, *_control_box(data), data.head)
    return model, data


def _control_box(data: TrajectorySet) -> tuple[np.ndarray, np.ndarray]:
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


def train(model: LiftedModel | str, data: TrajectorySet, config: TrainConfig | None = None,
          checkpoint: str | Path | None = None, resume_run: bool = True, progress: bool = True,
          extra: dict | None = None, stop_at: int | None = None,
          evaluate: Callable[[LiftedModel], dict[str, float]] | None = None,
          init: str | Path | None = None) -> TrainResult:
    """Train a model on trajectories with the multi-step loss and the curriculum.

    Args:
        model: a model, or a kind ("koopman", "convex", "extended") built with the "small"
            config and the data's sizes after seeding torch with ``config.seed``. A model
            passed in keeps its initialization: seed torch before building it.
        data: training trajectories; the model's head names pick the supervised columns.
        config: the training configuration.
        checkpoint: path of the checkpoint written every ``checkpoint_every`` steps and at the
            end; if it exists and ``resume_run`` is set, training continues from it.
        progress: show a tqdm bar with the running losses.
        extra: JSON-able metadata stored in the checkpoint (the command, say).
        stop_at: stop (and checkpoint) after this step, as an interruption would.
        evaluate: called on the model (eval mode, no gradients) every ``eval_every`` steps
            and at the end; its numbers, with the step and the wall time so far, form the
            learning curve. Its time is left off the training clock.
        init: a checkpoint of a converged run to start from (fine-tuning): its weights, not
            its optimizer or schedule (``ekm_lite.checkpoint._load_init``).

    Example:
        >>> from ekm_lite.systems import DoubleWell
        >>> data = DoubleWell().dataset(n_steps=4_000, n_chains=4, cache=False, progress=False)
        >>> result = train("koopman", data, TrainConfig(steps=2, batch=8), progress=False)
        >>> result.log[-1]["step"], result.nonfinite_steps
        (2, 0)
    """
    config = config or TrainConfig()
    device = config.resolved_device()
    with torch_threads(config.threads):
        torch.manual_seed(config.seed)
        model, data = _prepared(model, data)
        resuming = checkpoint is not None and resume_run and Path(checkpoint).exists()
        run_extra = dict(extra or {})
        if init is not None and not resuming:
            run_extra["init"] = _load_init(model, init, data, config.seed)
        model.to(device)
        optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
        generator = torch.Generator().manual_seed(config.seed)
        start, log, earlier = 0, [], 0.0
        if resuming:
            state = _resume(checkpoint, model, optimizer, generator, device)
            start, log, earlier = state["step"], state["log"], state.get("wall_time")
            run_extra = {**state["extra"], **run_extra}
        curve = run_extra.setdefault("curve", [])
        backoff = run_extra.get("lr_backoff", 1.0)  # halved at every non-finite step
        nonfinite = run_extra.get("nonfinite_steps", 0)
        sampler = WindowSampler(data, model.config.history, config.rollout_end, device,
                                generator)
        consistency = config.consistency_steps if config.consistency_weight > 0 else None
        began, paused = time.perf_counter(), 0.0

        def clock() -> float | None:  # training wall time so far, evaluations left out
            now = time.perf_counter() - began - paused
            return None if earlier is None else earlier + now

        def point(step: int) -> None:  # one learning-curve point, off the clock
            nonlocal paused
            if evaluate is None or any(p["step"] == step for p in curve):
                return
            took = time.perf_counter()
            model.eval()
            with torch.no_grad():
                curve.append({"step": step, "wall_s": clock(), **evaluate(model)})
            model.train()
            paused += time.perf_counter() - took

        def save(step: int) -> None:
            run_extra.update(lr_backoff=backoff, nonfinite_steps=nonfinite)
            _save_checkpoint(checkpoint, model, optimizer, step, asdict(config), generator, log,
                            run_extra, clock())

        end = config.steps if stop_at is None else min(stop_at, config.steps)
        if init is not None and not resuming and config.eval_every:
            point(0)  # a fine-tune's curve starts at its init
        model.train()
        running, counted, in_a_row = {}, 0, 0  # the terms summed since the last log entry
        bar = tqdm(range(start, end), initial=start, total=config.steps, disable=not progress,
                   desc=f"train {model.kind}", unit="step")
        for step in bar:
            lr = config.learning_rate(step) * backoff
            for group in optimizer.param_groups:
                group["lr"] = lr
            n = config.rollout_length(step)
            terms = multistep_loss(model, sampler.sample(config.batch, n), generator,
                                   consistency, config.output_weight)
            total = sum(config.weight(name) * value for name, value in terms.items())
            optimizer.zero_grad(set_to_none=True)
            finite = bool(torch.isfinite(total))
            if finite:
                total.backward()
                norm = torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
                finite = bool(torch.isfinite(norm))
            if not finite:  # skip the step, slow down, and count it
                nonfinite, in_a_row, backoff = nonfinite + 1, in_a_row + 1, backoff / 2
                if in_a_row >= _MAX_NONFINITE_IN_A_ROW:
                    raise FloatingPointError(f"{in_a_row} non-finite steps in a row up to step "
                                             f"{step}: the loss is {total.item()}")
                continue
            optimizer.step()
            in_a_row = 0
            for key, value in terms.items():
                running[key] = running.get(key, 0.0) + value.item()
            counted += 1
            if (step + 1) % config.log_every == 0 or step + 1 == config.steps:
                entry = {"step": step + 1, "rollout": n, "lr": lr,
                         **{k: v / counted for k, v in running.items()}}
                log.append(entry)
                running, counted = {}, 0
                bar.set_postfix({k: f"{v:.2e}" for k, v in entry.items() if k != "step"})
            if config.eval_every and (step + 1) % config.eval_every == 0:
                point(step + 1)
            if checkpoint is not None and config.checkpoint_every and \
                    (step + 1) % config.checkpoint_every == 0:
                save(step + 1)
        if end == config.steps:
            point(end)
        if checkpoint is not None:
            save(end)
        model.eval()
        wall = clock()
        return TrainResult(model=model, config=config, log=log, curve=curve,
                           wall_time=time.perf_counter() - began - paused if wall is None
                           else wall, wall_time_complete=wall is not None,
                           nonfinite_steps=nonfinite, device=device)
