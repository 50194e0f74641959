"""Where the tracker is trained: HybridSampler -> PairDataset -> OSTrack -> tracking_loss, in one process or DDP.

A run folder holds `config.toml` (the resolved config), `metrics.jsonl` (one line per step), `checkpoints/
epoch_NNNN.pt` (each epoch, atomic), `last.pt` (the newest state: an epoch's, or a mid-epoch one written on
SIGINT/SIGTERM) and `loss.png`. `train(..., resume=True)` continues from `last.pt` exactly: model, optimiser,
scheduler, sampler position and RNG states are restored, and every sample is a pure function of (seed, epoch,
position), so on CPU the resumed steps repeat the uninterrupted run's losses.

Under `torchrun` the process group comes from the environment (NCCL on CUDA, gloo on CPU); each rank trains on
its strided slice of the epoch's stream (`HybridSampler`), DDP averages the gradients, and only rank 0 logs and
writes checkpoints.
"""

import dataclasses
import json
import math
import os
import random
import shutil
import signal
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader

from uoht_data.errors import TrainError
from uoht_data.manifest.load import load_manifest
from uoht_data.pairs.config import PairConfig
from uoht_data.pairs.dataset import PairDataset, collate_pairs
from uoht_data.sampling import HybridSampler
from uoht_data.tracker.checkpoint import (
    config_from_checkpoint,
    load_net_state,
    load_ostrack_checkpoint,
    load_pretrained_backbone,
    read_checkpoint,
    save_checkpoint,
)
from uoht_data.tracker.loss import LossWeights, tracking_loss
from uoht_data.tracker.model import OSTrack, ce_keep_rate, centre_template_mask, create_tracker
from uoht_data.tracker.optim import build_optimizer, build_scheduler, clip_gradients
from uoht_data.tracker.train_config import RESUME_FIXED, TrainConfig, config_to_toml

LOSS_KEYS = ("loss", "loss_focal", "loss_giou", "loss_l1", "iou")


@dataclass(frozen=True)
class TrainResult:
    """How a run ended: the last completed epoch, the global step, whether a signal stopped it, the bare model."""

    out: Path
    epoch: int
    step: int
    interrupted: bool
    model: OSTrack


@dataclass(frozen=True)
class _Dist:
    """This process's place in the job (rank 0 of 1 without torchrun)."""

    rank: int
    world_size: int
    device: torch.device
    owns_group: bool  # we created the process group, so we destroy it

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def _select_device(name: str, local_rank: int) -> torch.device:
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainError("device = 'cuda' but CUDA is not available")
    if name == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    return torch.device("cuda", local_rank)


def _init_distributed(config: TrainConfig) -> _Dist:
    """Join the torchrun job described by the environment (WORLD_SIZE > 1), or run as a single process."""
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = _select_device(config.device, local_rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if dist.is_available() and dist.is_initialized():
        return _Dist(dist.get_rank(), dist.get_world_size(), device, owns_group=False)
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
        return _Dist(0, 1, device, owns_group=False)
    dist.init_process_group(backend="nccl" if device.type == "cuda" else "gloo")
    return _Dist(dist.get_rank(), dist.get_world_size(), device, owns_group=True)


def _rng_state() -> dict[str, object]:
    """This process's global RNG states as plain data and tensors (readable with weights_only=True)."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    return {
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
        "numpy": {"kind": kind, "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                  "has_gauss": int(has_gauss), "cached": float(cached)},
        "python": random.getstate(),
    }


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    if state["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached"]))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def _init_worker(worker_id: int) -> None:
    """DataLoader worker setup: one thread each (the workers share the cores), and Ctrl-C ignored: it reaches the
    whole process group, and the main process finishes its step, checkpoints and then ends the workers itself.

    Samples are seeded per item (`SampleItem.seed`), so nothing here affects the data; the global generators are
    seeded from torch's per-worker seed only so that any library drawing from them is reproducible too.
    """
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    seed = torch.initial_seed()
    np.random.seed(seed % 2**32)
    random.seed(seed)


class _StopOnSignal:
    """While active, SIGINT/SIGTERM ask the loop to checkpoint and stop after the current step; a second SIGINT
    interrupts at once. Signals can only be caught in the main thread; elsewhere this does nothing.

    A SIGTERM sent to the process group (a batch scheduler's) also kills the DataLoader workers, and torch's
    SIGCHLD handler would then raise in the middle of the step; so once a stop is requested SIGCHLD is left at
    its default and the loader's error about dead workers is taken as the end of the epoch (`_batches`).
    """

    def __init__(self) -> None:
        self.requested: int | None = None
        self._previous: dict[int, object] = {}

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self.requested is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        if self.requested is None:
            self._previous.setdefault(signal.SIGCHLD, signal.signal(signal.SIGCHLD, signal.SIG_DFL))
        self.requested = signum

    def __enter__(self) -> "_StopOnSignal":
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)  # type: ignore[arg-type]


class _MetricsLog:
    """RUN/metrics.jsonl, appended one JSON line per step (rank 0 only)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = path.open("a", encoding="utf-8")

    def write(self, record: Mapping[str, object]) -> None:
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _truncate_metrics(path: Path, last_step: int) -> None:
    """Drop lines logged after the checkpoint being resumed (a hard kill can leave some), atomically."""
    if not path.is_file():
        return
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    kept = [line for line in lines if line.strip() and json.loads(line)["step"] <= last_step]
    if len(kept) != len(lines):
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text("".join(kept), encoding="utf-8")
        os.replace(tmp, path)


def read_metrics(path: str | Path) -> list[dict[str, Any]]:
    """The records of a run's metrics.jsonl, in order."""
    return [json.loads(line) for line in Path(path).read_text(encoding="utf-8").splitlines() if line.strip()]


def plot_losses(metrics: str | Path, png: str | Path) -> Path:
    """Write the loss curves of a run (total and weighted parts per step, epoch means, learning rate) as a PNG."""
    from matplotlib.figure import Figure  # no pyplot: no global figure state, no GUI backend

    records = read_metrics(metrics)
    weights = LossWeights()
    step = np.array([r["step"] for r in records])
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax, ax_lr = fig.subplots(2, 1, sharex=True, height_ratios=(3, 1))
    for key, weight, label in (("loss", 1.0, "total"), ("loss_focal", weights.focal, "focal"),
                               ("loss_giou", weights.giou, f"{weights.giou:g} x GIoU"),
                               ("loss_l1", weights.l1, f"{weights.l1:g} x L1")):
        ax.plot(step, weight * np.array([r[key] for r in records]), linewidth=0.8, label=label)
    epochs = np.array([r["epoch"] for r in records])
    ends = [int(step[epochs == e].max()) for e in np.unique(epochs)]
    means = [float(np.mean([r["loss"] for r in records if r["epoch"] == e])) for e in np.unique(epochs)]
    ax.plot(ends, means, "ko-", markersize=3, linewidth=1, label="total, epoch mean")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    ax_lr.plot(step, [r["lr"] for r in records], color="tab:gray", drawstyle="steps-post")
    ax_lr.set_ylabel("lr (head)")
    ax_lr.set_xlabel("step")
    ax_lr.grid(alpha=0.3)
    png = Path(png)
    fig.savefig(png, dpi=100)
    return png


def _link_or_copy(src: Path, dst: Path) -> None:
    """Make `dst` the same file as `src` atomically: a hard link where the file system allows it, else a copy."""
    tmp = dst.with_name(f".{dst.name}.{os.getpid()}.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(src, tmp)
    except OSError:
        shutil.copyfile(src, tmp)
    os.replace(tmp, dst)


def _check_resume(saved: Mapping[str, object], config: TrainConfig, path: Path) -> None:
    current = dataclasses.asdict(config)
    changed = [f"{key} ({saved.get(key)!r} -> {current[key]!r})" for key in RESUME_FIXED
               if saved.get(key) != current[key]]
    if changed:
        raise TrainError(f"cannot resume with a different {', '.join(changed)}; these fix the model and the "
                         "sample stream (epochs, lr and num_workers may change)", path)


def _open_run(out: Path, resume: bool) -> dict[str, Any] | None:
    """The checkpoint to resume from (None for a new run), refusing to overwrite a run that is not resumed."""
    last = out / "last.pt"
    if out.exists() and not out.is_dir():
        raise TrainError("run folder is a file", out)
    if resume:
        if not last.is_file():
            raise TrainError("nothing to resume: no last.pt in the run folder", out)
        return read_checkpoint(last)
    if last.exists() or (out / "metrics.jsonl").exists():
        raise TrainError("run folder already holds a run; pass --resume to continue it or choose another --out", out)
    return None


def _build_loader(dataset: PairDataset, sampler: HybridSampler, config: TrainConfig, cuda: bool) -> DataLoader:
    generator = torch.Generator()
    generator.manual_seed(config.seed)  # the workers' base seed, independent of the global RNG
    return DataLoader(
        dataset,
        batch_size=config.batch_size,
        sampler=sampler,
        num_workers=config.num_workers,
        collate_fn=collate_pairs,
        pin_memory=cuda,
        drop_last=True,  # OSTrack's training loader drops the last partial batch
        # Workers are forked per epoch, so none outlives an epoch or `train`; forking is cheap next to an epoch's
        # thousands of steps, as the dataset's albumentations transforms are built before the fork (`_Run`).
        persistent_workers=False,
        worker_init_fn=_init_worker,
        generator=generator,
    )


def _batches(loader: DataLoader, stop: _StopOnSignal) -> Iterator[dict[str, Any]]:
    """The loader's batches; workers killed by the signal that asked us to stop end the epoch instead of raising."""
    iterator = iter(loader)
    while True:
        try:
            batch = next(iterator)
        except StopIteration:
            return
        except RuntimeError:
            if stop.requested is None:
                raise
            return
        yield batch


def _progress(enabled: bool, epochs: int) -> Any:
    """A rich progress bar (epoch, step, loss, lr, samples/s) or None."""
    if not enabled:
        return None
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    return Progress(
        TextColumn(f"epoch {{task.fields[epoch]}}/{epochs}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("loss {task.fields[loss]:.4f}  lr {task.fields[lr]:.2e}  {task.fields[sps]:.1f} samples/s"),
        TimeRemainingColumn(), console=Console(stderr=True), transient=False,
    )


def train(config: TrainConfig, out: str | Path, resume: bool = False, progress: bool = False) -> TrainResult:
    """Train (or, with `resume`, continue) the run in folder `out`; see the module docstring for what it writes.

    Returns when the configured epochs are done or after SIGINT/SIGTERM, which write a mid-epoch `last.pt`
    first (`TrainResult.interrupted`). Config, run-folder and resume problems are `TrainError`s; data problems
    are the manifest's and sources' own errors. `progress` shows a rich progress bar on rank 0.
    """
    config = config.resolved()
    out = Path(out).resolve()
    ctx = _init_distributed(config)
    try:
        saved = _open_run(out, resume)
        if saved is not None:
            _check_resume(saved["extra"]["train_config"], config, out / "last.pt")
        if ctx.world_size > 1:
            dist.barrier()  # every rank has checked the run folder before rank 0 writes to it
        return _Run(config, out, ctx, saved).run(progress)
    finally:
        if ctx.owns_group:
            dist.destroy_process_group()


class _Run:
    """One run's state in this process: model, optimiser, schedule, sampler, loader and position."""

    def __init__(self, config: TrainConfig, out: Path, ctx: _Dist, saved: Mapping[str, Any] | None) -> None:
        self.config, self.out, self.ctx = config, out, ctx
        self.optim_cfg = config.optim()
        manifest = load_manifest(config.manifest)
        self.source_names = list(manifest.info["sources"])
        _seed_everything(config.seed + ctx.rank)
        self.bare = self._build_model(saved)
        self.optimizer = build_optimizer(self.bare, self.optim_cfg)
        self.scheduler = build_scheduler(self.optimizer, self.optim_cfg)
        self.sampler = HybridSampler(manifest, config.samples_per_epoch, weights=config.weights, seed=config.seed,
                                     rank=ctx.rank, world_size=ctx.world_size,
                                     group_by=config.group_by)  # type: ignore[arg-type]
        mcfg = self.bare.cfg
        pair_cfg = PairConfig(template_size=mcfg.template_size, search_size=mcfg.search_size, stride=mcfg.patch_size,
                              crop_convention=config.crop_convention)
        self.cuda = ctx.device.type == "cuda"
        dataset = PairDataset(manifest, pair_cfg, seed=config.seed)
        dataset.photometric  # noqa: B018 - build the albumentations transforms (a 1 s import) once, before any fork
        self.loader = _build_loader(dataset, self.sampler, config, self.cuda)
        self.steps_per_epoch = len(self.sampler) // config.batch_size
        if self.steps_per_epoch == 0:
            raise TrainError(f"samples_per_epoch {config.samples_per_epoch} over {ctx.world_size} process(es) is "
                             f"less than one batch of {config.batch_size} per process")
        self.epoch, self.batches_done, self.step = 1, 0, 0
        if saved is not None:
            self._restore(saved["extra"], saved)
        self.model: torch.nn.Module = self.bare
        if ctx.world_size > 1:
            self.model = DistributedDataParallel(self.bare, device_ids=[ctx.device.index] if self.cuda else None)
        # OSTrack's CE schedule moves one keep rate for all CE blocks; its target is the configured ratio.
        self.keep_target = mcfg.ce_keep_ratio[0] if mcfg.ce_keep_ratio else 1.0
        self.template_mask: torch.Tensor | None = None

    def _build_model(self, saved: Mapping[str, Any] | None) -> OSTrack:
        model = create_tracker(self.config.size)
        last = self.out / "last.pt"
        if saved is not None:
            if config_from_checkpoint(saved, last) != model.cfg:
                raise TrainError(f"last.pt holds another architecture than size {self.config.size!r}", last)
            load_net_state(model, saved["net"], last)
        else:
            if self.config.pretrained_backbone:
                load_pretrained_backbone(model, self.config.pretrained_backbone)
            if self.config.init_checkpoint:
                load_ostrack_checkpoint(model, self.config.init_checkpoint)
        return model.to(self.ctx.device)

    def _restore(self, extra: Mapping[str, Any], saved: Mapping[str, Any]) -> None:
        """Optimiser, schedule, position in the run and RNG states of a checkpoint."""
        self.optimizer.load_state_dict(saved["optimizer"])
        self.scheduler.load_state_dict(saved["scheduler"])
        self.scheduler.step_size = self.optim_cfg.lr_drop_epoch  # an extended run decays at 80 % of its new length
        self.step = int(extra["step"])
        if extra["epoch_complete"]:
            self.epoch = int(extra["epoch"]) + 1
        else:
            self.sampler.load_state_dict(extra["sampler"])
            self.epoch = int(extra["epoch"])
            # Counted from the whole job's position, so that a resume on another world size starts right too.
            consumed = int(extra["sampler"]["consumed_global"])
            self.batches_done = consumed // (self.ctx.world_size * self.config.batch_size)
        states = extra["rng"]
        if len(states) == self.ctx.world_size:
            _set_rng_state(states[self.ctx.rank])
        else:  # another world size: the run cannot repeat exactly anyway, so reseed per (seed, epoch, rank)
            _seed_everything(hash((self.config.seed, self.epoch, self.ctx.rank)) % 2**63)

    def save(self, path: Path, complete: bool) -> None:
        """Write this run's state (rank 0; every rank contributes its RNG state)."""
        ctx = self.ctx
        states: list[object] = [None] * ctx.world_size
        if ctx.world_size > 1:
            dist.all_gather_object(states, _rng_state())
        else:
            states = [_rng_state()]
        if ctx.is_main:
            extra = {"epoch": self.epoch, "batches_done": self.batches_done, "epoch_complete": complete,
                     "step": self.step, "rng": states, "world_size": ctx.world_size,
                     "sampler": self.sampler.state_dict(consumed=self.batches_done * self.config.batch_size),
                     "train_config": dataclasses.asdict(self.config)}
            save_checkpoint(path, self.bare, self.optimizer, self.scheduler, extra=extra,
                            crop_convention=self.config.crop_convention)
        if ctx.world_size > 1:
            dist.barrier()

    def train_step(self, batch: Mapping[str, Any], keep_rate: float, stop_requested: bool) -> tuple[dict, bool]:
        """One optimiser step; returns the losses averaged over ranks and whether any rank was asked to stop."""
        device = self.ctx.device
        template, search, box, heatmap = (batch[k].to(device, non_blocking=True)
                                          for k in ("template", "search", "search_box", "heatmap"))
        if self.template_mask is None or self.template_mask.shape[0] != template.shape[0]:
            self.template_mask = centre_template_mask(template.shape[0], self.bare.cfg.template_feat_sz, device)
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.cuda and self.config.bf16):
            outputs = self.model(template, search, ce_keep_rate=keep_rate, template_mask=self.template_mask)
        losses = tracking_loss(outputs, box, heatmap)
        self.optimizer.zero_grad(set_to_none=True)
        losses["loss"].backward()
        grad_norm = clip_gradients(self.bare, self.optim_cfg)
        self.optimizer.step()
        self.batches_done += 1
        self.step += 1
        # Losses, samples per source and the stop flag travel in one collective: every rank logs the same numbers
        # and stops at the same step.
        drawn = [m["source"] for m in batch["meta"]]
        counts = [float(drawn.count(name)) for name in self.source_names]
        tail = torch.tensor([*counts, float(stop_requested)], device=device)
        shared = torch.cat([torch.stack([losses[k].detach().float() for k in LOSS_KEYS]), tail])
        if self.ctx.world_size > 1:
            dist.all_reduce(shared)
        values = shared.tolist()
        record: dict[str, Any] = {key: v / self.ctx.world_size for key, v in zip(LOSS_KEYS, values, strict=False)}
        record["sources"] = {name: int(n) for name, n in zip(self.source_names, values[len(LOSS_KEYS):-1], strict=True)}
        if not math.isfinite(record["loss"]):
            raise TrainError(f"loss is not finite at epoch {self.epoch} step {self.step}: {record}; last.pt holds "
                             "the last finite state", self.out)
        record.update(lr=self.optimizer.param_groups[0]["lr"], lr_backbone=self.optimizer.param_groups[1]["lr"],
                      grad_norm=grad_norm)
        return record, values[-1] > 0

    def run(self, progress: bool) -> TrainResult:
        out, ctx, config = self.out, self.ctx, self.config
        metrics = None
        if ctx.is_main:
            (out / "checkpoints").mkdir(parents=True, exist_ok=True)
            (out / "config.toml").write_text(config_to_toml(config), encoding="utf-8")
            _truncate_metrics(out / "metrics.jsonl", self.step)
            metrics = _MetricsLog(out / "metrics.jsonl")
        bar = _progress(progress and ctx.is_main, config.epochs)
        interrupted = False
        last_done = self.epoch - 1
        deadline = None if config.max_minutes is None else time.monotonic() + 60 * config.max_minutes
        try:
            with _StopOnSignal() as stop:
                while self.epoch <= config.epochs and not interrupted and not self._past(deadline):
                    interrupted = self._epoch(stop, metrics, bar)
                    if self.batches_done < self.steps_per_epoch:  # stopped by a signal inside the epoch
                        self.save(out / "last.pt", complete=False)
                        break
                    self.scheduler.step()
                    epoch_file = out / "checkpoints" / f"epoch_{self.epoch:04d}.pt"
                    self.save(epoch_file, complete=True)
                    if ctx.is_main:
                        _link_or_copy(epoch_file, out / "last.pt")
                    last_done = self.epoch
                    self.epoch += 1
                    self.batches_done = 0
        finally:
            if bar is not None:
                bar.stop()
            if metrics is not None:
                metrics.close()
        if ctx.is_main and (out / "metrics.jsonl").stat().st_size:
            plot_losses(out / "metrics.jsonl", out / "loss.png")
        return TrainResult(out=out, epoch=last_done, step=self.step, interrupted=interrupted, model=self.bare)

    def _past(self, deadline: float | None) -> bool:
        """Whether the wall-clock budget is spent (agreed across ranks, so all stop after the same epoch)."""
        if deadline is None:
            return False
        past = torch.tensor([float(time.monotonic() > deadline)], device=self.ctx.device)
        if self.ctx.world_size > 1:
            dist.all_reduce(past, op=dist.ReduceOp.MAX)
        return bool(past.item())

    def _epoch(self, stop: _StopOnSignal, metrics: _MetricsLog | None, bar: Any) -> bool:
        """The rest of the current epoch; True when a signal asked to stop."""
        config, world = self.config, self.ctx.world_size
        if self.batches_done == 0:
            self.sampler.set_epoch(self.epoch)
        keep_rate = ce_keep_rate(self.epoch, self.keep_target, config.ce_start_epoch, config.ce_warm_epochs)
        self.model.train()
        if bar is not None:
            if not bar.tasks:
                bar.start()
                bar.add_task("train", total=self.steps_per_epoch, epoch=self.epoch, loss=float("nan"), lr=0.0, sps=0.0)
            bar.reset(bar.task_ids[0], total=self.steps_per_epoch, completed=self.batches_done)
            bar.update(bar.task_ids[0], epoch=self.epoch)
        stop_agreed = False
        last = time.perf_counter()
        for batch in _batches(self.loader, stop):
            ready = time.perf_counter()
            losses, stop_agreed = self.train_step(batch, keep_rate, stop.requested is not None)
            now = time.perf_counter()
            step_time = max(now - last, 1e-9)
            record = {"epoch": self.epoch, "step": self.step, "batch": self.batches_done, **losses,
                      "keep_rate": keep_rate, "samples_per_s": config.batch_size * world / step_time,
                      "data_wait_fraction": (ready - last) / step_time, "step_time_s": step_time,
                      "redraws": sum(len(m["redraws"]) for m in batch["meta"]), "time": time.time()}
            last = now
            if metrics is not None:
                metrics.write(record)
            if bar is not None:
                bar.update(bar.task_ids[0], completed=self.batches_done, loss=record["loss"], lr=record["lr"],
                           sps=record["samples_per_s"])
            if stop_agreed:
                break
        # Under DDP only the agreed flag counts, so that every rank leaves the loop at the same step.
        return stop_agreed or (world == 1 and stop.requested is not None)


__all__ = ["LOSS_KEYS", "TrainResult", "plot_losses", "read_metrics", "train"]
