"""Training loop: AdamW (decay on Linear weights), cosine to zero per step, clipping; per epoch
train/val loss and forecasting metrics to a CSV and a PNG; a checkpoint (with the optimiser,
scheduler, RNG and progress, so `p2dbm train --resume` continues the run) every N steps and
after every epoch."""
from __future__ import annotations

import csv
import dataclasses
import functools
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from planner_service.data.episodes import data_fingerprint, manifest_hash
from planner_service.data.store import Store, ensure_store
from planner_service.data.search_plans import EGO_TARGETS, LOGIT_TARGET, ego_targets
from planner_service.model import checkpoint
from planner_service.model.config import FeatureConfig, ModelConfig, Preset, TrainConfig, from_dict
from planner_service.model.features import to_tensors
from planner_service.model.loss import METRICS, group_counts, loss, metric_sums
from planner_service.model.network import P2DBM, count_parameters, decay_groups

TRAIN_ONLY = {"all": None, "ego-modes": ("anchors_ego", "ego_adapter."), "ego-logits": ("ego_logit_adapter.",)}
"""What a run trains (`train(train_only=...)`): every weight, or only the ego's own (`ego-modes`:
its anchor embeddings and, with `ModelConfig.ego_adapter`, its adapter). The encoder, decoder and
heads are shared by every vehicle, so with them frozen the forecasts of the others, the world
model of the search, stay exactly those of the `--init` model while the ego's K modes and their
probabilities move."""
EVAL_SAMPLES = 8  # cvae: latents drawn from the prior for the K = 8 metrics
BUCKET_BATCHES = 16
"""Batching by scene size: each run of 16 batches of the shuffled order is sorted by vehicle
count before it is cut into batches (then the batches are shuffled), so a batch pads to the
size of similar scenes (`to_tensors` trims to the longest): about half the attention work of
random batches on route-aware data, and every sample is still seen once per epoch."""


def epoch_batches(order: np.ndarray, n_veh: np.ndarray, batch_size: int, rng: np.random.Generator,
                  bucket: bool = True) -> list[np.ndarray]:
    """One epoch's batches (sample indices) from an already shuffled `order`. n_veh [N]: valid
    vehicles per sample (the sort key). Deterministic given rng's state."""
    if not bucket:
        return [order[s : s + batch_size] for s in range(0, len(order), batch_size)]
    chunk = batch_size * BUCKET_BATCHES
    batches = []
    for c in range(0, len(order), chunk):
        part = order[c : c + chunk]
        part = part[np.argsort(n_veh[part], kind="stable")]
        batches += [part[s : s + batch_size] for s in range(0, len(part), batch_size)]
    return [batches[i] for i in rng.permutation(len(batches))]


def forward_loss(model: P2DBM, batch: dict, kl_weight: float, counts: tuple[float, float] | None = None):
    fut = (batch["fut"], batch["fut_mask"])
    pred = model(batch, future=fut if model.cfg.variant == "cvae" else None)
    return pred, loss(pred, batch["fut"], batch["fut_mask"], batch["veh_mask"], kl_weight, counts,
                      batch.get(LOGIT_TARGET))


def draws_random(model: P2DBM) -> bool:
    """Whether a training pass draws random numbers (dropout, the CVAE's latent sample): its
    chunks then run one after the other, so the draws keep their order (a resumed run repeats)."""
    return model.cfg.variant == "cvae" or any(isinstance(m, torch.nn.Dropout) and m.p > 0 for m in model.modules())


def batch_grads(model: P2DBM, raw: dict, kl_weight: float, chunks: int = 1, threads: int = 1,
                trim: bool = True) -> tuple[torch.Tensor, dict[str, float]]:
    """Forward and backward of one training batch (numpy arrays, `Store.batch`): sets every
    parameter's .grad to the batch's gradient and returns (loss, its parts).

    chunks = 1: the batch as one pass, trimmed to its longest block (`to_tensors`). chunks > 1:
    the samples sorted by road point count (then vehicle count) and cut into `chunks` pieces, each trimmed to its own
    longest block (less padding) and averaged over the whole batch's counts (`group_counts`),
    so the chunks' losses and gradients sum to the batch's (the same up to float rounding).
    threads > 1 runs the chunks on that many Python threads, every torch op on one thread
    (small ops scale better across chunks than within an op); models that draw random numbers
    (`draws_random`) run their chunks in order. trim=False: no trimming (the padded baseline
    of benchmarks/bench_train.py)."""
    conv = to_tensors if trim else (lambda r: {k: torch.as_tensor(v) for k, v in r.items()})
    n = len(raw["veh_mask"])
    chunks = max(1, min(chunks, n))
    if chunks == 1:
        b = conv(raw)
        _, (l, parts) = forward_loss(model, b, kl_weight)
        _check(l, parts)
        l.backward()
        return l.detach(), parts
    counts = group_counts(torch.as_tensor(raw["fut_mask"]), torch.as_tensor(raw["veh_mask"]))
    # batches already hold scenes of similar vehicle counts (`epoch_batches`); their road
    # point counts vary more (the longest pads every scene): chunks by road points
    order = np.lexsort((raw["veh_mask"].sum(1), raw["road_mask"].sum(1)))
    pieces = [{k: v[idx] for k, v in raw.items()} for idx in np.array_split(order, chunks)]
    params = [p for p in model.parameters() if p.requires_grad]

    def one(piece: dict, set_threads: bool = False):
        if set_threads:
            torch.set_num_threads(1)  # this worker's ops on one thread (the setting is per thread)
        _, (l, parts) = forward_loss(model, conv(piece), kl_weight, counts)
        if not torch.isfinite(l):
            return l.detach(), parts, None
        return l.detach(), parts, torch.autograd.grad(l, params, allow_unused=True)

    if threads > 1 and not draws_random(model):
        prev = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            results = [j.result() for j in [_pool(threads).submit(one, pc, True) for pc in pieces]]
        finally:
            torch.set_num_threads(prev)
    else:
        results = [one(pc) for pc in pieces]
    total = sum(r[0] for r in results)
    parts = {k: sum(r[1][k] for r in results) for k in results[0][1]}
    _check(total, parts)
    for i, p in enumerate(params):  # summed in chunk order: the same result on any thread count
        g = [r[2][i] for r in results if r[2][i] is not None]
        p.grad = _sum(g) if g else None
    return total, parts


def _sum(gs: list[torch.Tensor]) -> torch.Tensor:
    out = gs[0]
    for g in gs[1:]:
        out = out + g
    return out


def _check(l: torch.Tensor, parts: dict) -> None:
    if not torch.isfinite(l):
        raise FloatingPointError(f"non-finite loss: {parts}")


@functools.lru_cache(maxsize=None)
def _pool(threads: int) -> ThreadPoolExecutor:
    """One pool per thread count, made at the first threaded batch."""
    return ThreadPoolExecutor(threads, thread_name_prefix="p2dbm-train")


@torch.no_grad()
def evaluate(model: P2DBM, store: Store, batch_size: int, kl_weight: float, max_batches: int | None = None,
             progress: bool = False) -> dict[str, float]:
    """Validation loss and metrics (cvae metrics from EVAL_SAMPLES prior samples)."""
    model.eval()
    sums: dict[str, list[float]] = {k: [0.0, 0.0] for k in METRICS}
    total, n = 0.0, 0
    for i, raw in enumerate(tqdm(store.batches(batch_size), desc="val", leave=False, disable=not progress)):
        if max_batches is not None and i >= max_batches:
            break
        b = to_tensors(raw)
        pred, (l, _) = forward_loss(model, b, kl_weight)
        total, n = total + float(l), n + 1
        if model.cfg.variant == "cvae":
            pred = model(b, num_samples=EVAL_SAMPLES)
        for k, (s, c) in metric_sums(pred.mean, pred.logits, b["fut"], b["fut_mask"], b["veh_mask"],
                                      model.fc.scale_m).items():
            sums[k][0] += s
            sums[k][1] += c
    out = {"val_loss": total / max(n, 1)}
    out.update({k: s / max(c, 1.0) for k, (s, c) in sums.items()})
    return out


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib  # lazy: matplotlib (the planner extra; 1 s to import), only for the curve

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

    ep = [r["epoch"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(ep, [r["train_loss"] for r in rows], label="train")
    ax[0].plot(ep, [r["val_loss"] for r in rows], label="val")
    ax[0].set_title("loss")
    for k in ("minADE", "minFDE", "ADE_ml", "FDE_ml"):
        ax[1].plot(ep, [r[k] for r in rows], label=k)
    ax[1].set_title("val displacement (m)")
    ax[2].plot(ep, [r["mode_acc"] for r in rows])
    ax[2].set_title("val mode accuracy")
    for a in ax:
        a.set_xlabel("epoch")
        a.grid(alpha=0.3)
    ax[0].legend()
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


@dataclasses.dataclass
class _Progress:
    """Where a run stands; saved in the checkpoint's meta so a run resumes mid-epoch.
    `epoch_rng` is the numpy Generator state at the start of `epoch` (the epoch's shuffle is
    redrawn from it); `step` = optimiser steps done in that epoch; loss/count/seconds so far."""

    epoch: int = 1
    step: int = 0
    global_step: int = 0
    epoch_rng: dict | None = None
    loss_sum: float = 0.0
    loss_n: int = 0
    epoch_s: float = 0.0
    wall_s: float = 0.0
    rows: list = dataclasses.field(default_factory=list)


def _save(out: Path, model: P2DBM, meta: dict, prog: _Progress, opt, sched) -> None:
    """Checkpoint (atomic), then its model card, then one line of OUT.steps.csv (global step,
    epoch, running train loss of the epoch, lr, wall s): a curve between epoch ends."""
    state = {"optimizer": opt.state_dict(), "scheduler": sched.state_dict(), "torch_rng": torch.get_rng_state()}
    full = {**meta, "progress": dataclasses.asdict(prog)}
    checkpoint.save(out, model, full, train_state=state)
    write_model_card(out.with_suffix(".md"), full, out)
    steps = out.with_suffix(".steps.csv")
    if prog.loss_n:
        new = not steps.is_file()
        with open(steps, "a") as f:
            if new:
                f.write("global_step,epoch,train_loss_running,lr,wall_s\n")
            f.write(f"{prog.global_step},{prog.epoch},{prog.loss_sum / prog.loss_n:.6g},{sched.get_last_lr()[0]:.6g},"
                    f"{prog.wall_s:.1f}\n")


def _write_curve(rows: list[dict], csv_path: Path, png_path: Path) -> None:
    tmp = csv_path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[-1]))
        w.writeheader()
        w.writerows(rows)
    tmp.replace(csv_path)
    _plot(rows, png_path)


def _freeze(model: P2DBM, train_only: str) -> None:
    """Only the parameters TRAIN_ONLY[train_only] names get gradients (all for "all"); AdamW skips
    the others (no gradient: no step, no decay), so they stay bit-identical."""
    names = TRAIN_ONLY[train_only]
    if names is None:
        return
    if model.cfg.variant != "multimodal":
        raise ValueError(f"train_only {train_only!r}: variant {model.cfg.variant} has no ego anchors "
                         "(multimodal models only)")
    if train_only == "ego-logits" and not model.cfg.ego_logit_adapter:
        raise ValueError("train_only 'ego-logits' trains the ego's logit adapter: give the model one "
                         "(--ego-logit-adapter WIDTH)")
    for n, prm in model.named_parameters():
        prm.requires_grad_(n.startswith(names))


def resume_preset(path: Path, epochs: int | None = None) -> tuple[Preset, str, dict]:
    """(preset, preset name, meta) of the run saved in checkpoint `path`; `epochs` extends it
    (the cosine schedule is then recomputed for the new total at the current step)."""
    meta = checkpoint.read_meta(path)
    if "progress" not in meta:
        raise checkpoint.CheckpointError(f"checkpoint {path} has no training state (made before --resume existed); "
                                         "train a new run, or start one from its weights with --init")
    tc = from_dict(TrainConfig, meta["train"])
    if epochs is not None:
        tc = dataclasses.replace(tc, epochs=epochs)
    p = Preset(from_dict(ModelConfig, meta["model"]), tc, from_dict(FeatureConfig, meta["features"]))
    return p, meta["preset"], meta



def train(data_dir: Path, out: Path, preset: Preset, preset_name: str, max_samples: int | None = None,
          store_dir: Path | None = None, progress: bool = True, val_batches: int | None = 64,
          extra_meta: dict[str, Any] | None = None, resume: bool = False, save_every: int = 500,
          init: Path | None = None, stop_after_steps: int | None = None, bucket: bool = True,
          new_data: bool = False, chunks: int = 1, threads: int = 1, ego_target: str = "logged",
          train_only: str = "all") -> dict[str, Any]:
    """Train; writes out (checkpoint: weights + optimiser, scheduler, RNG and progress), out.csv
    (one row per epoch), out.png, out.md. Saves atomically every `save_every` optimiser steps
    and after every epoch. `resume=True` continues the run saved in `out` (same data, subset,
    shuffles and schedule: the curve continues as if never interrupted); `init` starts a new
    run from another checkpoint's weights; `new_data=True` lets a resumed run go on with
    other data (e.g. a collection regenerated in a new session). `stop_after_steps` ends this
    call after that many steps without a final save (an interruption, for tests). `chunks`,
    `threads`: each batch in that many pieces of similar scene size on that many Python threads
    (`batch_grads`; the same gradient up to float rounding, so not a setting of the run: a
    resumed run may use others). `ego_target`: "plan" trains the ego's modes on the search's
    planned trajectories where the collection has them (data/search_plans.py; a resumed run keeps
    its own). `train_only`: a key of TRAIN_ONLY (a resumed run keeps its own). Returns the final meta."""
    tc = preset.train
    torch.manual_seed(tc.seed)
    rng = np.random.default_rng(tc.seed)
    sdir = ensure_store(data_dir, preset.features, store_dir, progress=progress)
    tr, va = Store(sdir, "train"), Store(sdir, "val")
    subset = rng.permutation(len(tr))[:max_samples] if max_samples else None
    n_train = len(tr) if subset is None else len(subset)
    base_order = np.arange(len(tr)) if subset is None else subset
    n_veh = np.asarray(tr.fields["veh_mask"]).sum(1)
    model = P2DBM(preset.model, preset.features)
    opt = torch.optim.AdamW(decay_groups(model, tc.weight_decay), lr=tc.lr, betas=tc.betas)
    per_epoch = math.ceil(n_train / tc.batch_size)
    steps = tc.epochs * per_epoch
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps)))
    out = Path(out)
    csv_path, png_path = out.with_suffix(".csv"), out.with_suffix(".png")
    if ego_target not in EGO_TARGETS:
        raise ValueError(f"ego_target must be one of {', '.join(EGO_TARGETS)}, got {ego_target!r}")
    if train_only not in TRAIN_ONLY:
        raise ValueError(f"train_only must be one of {', '.join(TRAIN_ONLY)}, got {train_only!r}")
    meta = {"preset": preset_name, "variant": preset.model.variant, "train": dataclasses.asdict(tc), "bucket": bucket,
            "ego_target": ego_target, "train_only": train_only,
            "chunks": chunks, "chunk_threads": threads,
            "data": {"dir": str(data_dir), "manifest_sha256": manifest_hash(data_dir),
                     "fingerprint": data_fingerprint(data_dir), "store": str(store_dir or ""),
                     "train_samples": n_train, "val_samples": len(va), "max_samples": max_samples},
            "git_commit": checkpoint.git_commit(), "params": count_parameters(model), **(extra_meta or {})}
    prog = _Progress()
    if resume:
        old, state = checkpoint.load_train_state(out)
        od, nd = old["meta"]["data"], meta["data"]
        key = "fingerprint" if "fingerprint" in od else "manifest_sha256"
        if od[key] != nd[key] or od["train_samples"] != n_train:
            if not new_data:
                raise checkpoint.CheckpointError(
                    f"checkpoint {out} was trained on other data ({od['dir']}, {od['train_samples']} samples; "
                    f"here {n_train}): resume with that --data, or pass --new-data to go on with this one")
            meta["data"]["previous"] = od
        model.load_state_dict(old["state_dict"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"])
        prog = _Progress(**old["meta"]["progress"])
        if "previous" in meta["data"]:  # other data: this epoch's shuffle is redrawn for it
            prog.epoch_rng, prog.step = None, min(prog.step, per_epoch - 1)
        meta["command"] = old["meta"].get("command", "?")
        meta["resumed"] = old["meta"].get("resumed", []) + [{"at_step": prog.global_step,
                                                             "command": (extra_meta or {}).get("command", "?")}]
        meta["init"] = old["meta"].get("init")
        bucket = meta["bucket"] = old["meta"].get("bucket", False)
        ego_target = meta["ego_target"] = old["meta"].get("ego_target", "logged")
        train_only = meta["train_only"] = old["meta"].get("train_only", "all")
        meta.update({k: old["meta"][k] for k in ("epochs_done", "wall_s", "final") if k in old["meta"]})
    elif init is not None:
        src, src_meta = checkpoint.load(init)
        try:  # a new ego adapter may start from a model without one (it starts as the identity)
            missing, unexpected = model.load_state_dict(src.state_dict(), strict=False)
            if unexpected or any(not k.startswith(("ego_adapter.", "ego_logit_adapter.")) for k in missing):
                raise RuntimeError(f"missing {missing[:3]}, unexpected {unexpected[:3]}")
        except RuntimeError as e:
            raise checkpoint.CheckpointError(f"--init {init}: its weights do not fit this model "
                                             f"({str(e).splitlines()[0][:120]})") from None
        meta["init"] = {"checkpoint": str(init), "sha256": checkpoint.file_sha256(init),
                        "epochs_done": src_meta.get("epochs_done")}
    _freeze(model, train_only)
    t_resume = time.time() - prog.wall_s
    done_this_call = 0
    while prog.epoch <= tc.epochs:
        epoch = prog.epoch
        if prog.epoch_rng is None:
            prog.epoch_rng = rng.bit_generator.state
        rng.bit_generator.state = prog.epoch_rng
        batches = epoch_batches(rng.permutation(base_order), n_veh, tc.batch_size, rng, bucket)
        model.train()
        te = time.time() - prog.epoch_s
        bar = tqdm(batches[prog.step :], total=per_epoch, initial=prog.step,
                   desc=f"epoch {epoch}/{tc.epochs}", disable=not progress, unit="batch")
        for idx in bar:
            if stop_after_steps is not None and done_this_call >= stop_after_steps:
                return meta
            opt.zero_grad(set_to_none=True)
            try:
                l, _ = batch_grads(model, ego_targets(tr.batch(idx), ego_target), tc.kl_weight, chunks, threads)
            except FloatingPointError as e:
                raise FloatingPointError(f"at epoch {epoch}: {e}") from None
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
            opt.step()
            sched.step()
            prog.loss_sum, prog.loss_n = prog.loss_sum + float(l.detach()), prog.loss_n + 1
            prog.step, prog.global_step, done_this_call = prog.step + 1, prog.global_step + 1, done_this_call + 1
            bar.set_postfix(loss=f"{prog.loss_sum / prog.loss_n:.3f}")
            if save_every and prog.global_step % save_every == 0 and prog.step < per_epoch:
                prog.epoch_s, prog.wall_s = time.time() - te, time.time() - t_resume
                _save(out, model, {**meta, "epochs_done": epoch - 1}, prog, opt, sched)
        train_s = time.time() - te
        row = {"epoch": epoch, "train_loss": prog.loss_sum / max(prog.loss_n, 1), "lr": sched.get_last_lr()[0],
               "train_samples_per_s": n_train / max(train_s, 1e-9)}
        row.update(evaluate(model, va, tc.batch_size, tc.kl_weight, val_batches))
        row["wall_s"] = time.time() - t_resume
        prog.rows.append(row)
        _write_curve(prog.rows, csv_path, png_path)
        prog = _Progress(epoch=epoch + 1, global_step=prog.global_step, epoch_rng=rng.bit_generator.state,
                         wall_s=row["wall_s"], rows=prog.rows)
        meta.update(epochs_done=epoch, wall_s=row["wall_s"], final=row)
        _save(out, model, meta, prog, opt, sched)
        if progress:
            tqdm.write(f"epoch {epoch}: " + " ".join(f"{k}={v:.4g}" for k, v in row.items() if k != "epoch"))
    return meta


def write_model_card(path: Path, meta: dict[str, Any], ckpt: Path | None = None) -> None:
    """A markdown card beside the checkpoint: how it was made, how to continue it, how well it does."""
    f, d, prog = meta.get("final"), meta["data"], meta.get("progress", {})
    manifest = Path(d["dir"]) / "manifest.json"
    collect = json.loads(manifest.read_text()).get("command", "?") if manifest.is_file() else "?"
    at = (f"; now in epoch {prog['epoch']} of {meta['train']['epochs']} at step {prog['step']}, "
          f"{prog['global_step']} steps in all" if prog.get("step") else "")
    lines = [
        f"# {meta['preset']} / {meta['variant']} forecasting checkpoint", "",
        f"- collect: `{collect}` (manifest sha256 `{d['manifest_sha256'][:16]}`)",
        f"- train: `{meta.get('command', '?')}`",
        f"- git commit: `{meta['git_commit']}`; {meta['params']:,} parameters",
        f"- samples: {d['train_samples']} train, {d['val_samples']} val; epochs done {meta.get('epochs_done', 0)}{at}; "
        f"wall time {prog.get('wall_s', meta.get('wall_s', 0.0)) / 60:.1f} min (training only, summed over sessions); "
        f"seed {meta['train']['seed']}",
        *([f"- weights initialised from `{meta['init']['checkpoint']}` (sha256 `{meta['init']['sha256'][:16]}`)"]
          if meta.get("init") else []),
        *([f"- continue this run (resumed {len(meta.get('resumed', []))} time(s) so far): "
           f"`p2dbm train --resume {ckpt} --data {d['dir']}` (`--epochs N` to lengthen it)"] if ckpt else []),
        "",
    ]
    if f:
        lines += ["| val metric after the last whole epoch (first val batches, m) | value |", "|---|---|",
                  *(f"| {k} | {f[k]:.3f} |" for k in ("val_loss", "minADE", "minFDE", "ADE_ml", "FDE_ml", "mode_acc",
                                                       "ego_minADE", "ego_minFDE"))]
    else:
        lines += ["No epoch finished yet: no validation metrics (per-step training loss: the `.steps.csv` beside it)."]
    lines += ["", "Full validation split vs constant velocity: `p2dbm forecast-eval --checkpoint THIS --data DIR`."]
    Path(path).write_text("\n".join(lines) + "\n")
