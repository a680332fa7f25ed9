"""The fine-tuning loop: datasets -> WallOSS trained with the report's recipe -> checkpoints + metrics.

Per step (report §2.2): L = L_flow + 0.01 L_act-CE + 0.01 L_mm-CE on a batch of 9:1 action /
multimodal draws; Muon on the experts' 2-D matrices and AdamW elsewhere (``policy.params``), one
warm-up + cosine schedule for both, global gradient clipping at 1.0. Every ``grad_share_every``
steps the gradient analysis of ``policy.train.grad_share`` is logged as well.

The same code runs alone or under ``torchrun`` (see ``policy.train.distributed``); rank 0 writes
metrics, progress and the shared checkpoint files, each rank its own optimizer / RNG / data shard.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tqdm.auto import tqdm

from policy.config import WallOSSConfig
from policy.data.normalize import NormStats, load_stats, save_stats
from policy.data.pipeline import ACTION_STATS, PipelineConfig, TrainingSet, WallDataset
from policy.data.seeding import seed_everything, worker_seed
from policy.errors import PolicyError
from policy.model import WallOSS
from policy.model.release import ACTION_FEATURE, STATE_FEATURE, is_release_dir, read_release_stats
from policy.params import optimizer_params
from policy.sequence import SequenceBuilder
from policy.train import distributed
from policy.train import resume_state as ckpt
from policy.train.collectives import broadcast_module_
from policy.train.config import TOKENIZER_KINDS, TrainConfig
from policy.train.data import BatchStream, common_fps, epoch_size, open_sources, tokenizer_chunks
from policy.train.ema import WeightEMA
from policy.train.grad_share import gradient_shares, term_weights, vl_expert_params
from policy.train.metrics import METRICS_FILE, MetricsWriter, truncate_after
from policy.train.optim import OptimConfig, TrainOptimizer, build_optimizer, build_schedule

STATUS_FILE = "status.json"  # {"state": "running" | "done" | "failed", ...}: read by app.jobs
RELEASE_DIR = "wall_oss_05"  # in a model folder: the same weights in LeRobot's wall_oss_05 layout
TOKENIZER_DIR = "tokenizer"  # the run's action tokenizer (fitted once, copied into each checkpoint)
LOSS_TERMS = ("loss", "flow", "act_ce", "mm_ce")


# -- pieces ---------------------------------------------------------------------------------------


def _is_train_checkpoint(path: Path) -> bool:
    return (path / ckpt.TRAINER_FILE).is_file()


def resolve_run(
    config: TrainConfig, resume: bool, given: dict[str, Any]
) -> tuple[TrainConfig, ckpt.LoadedCheckpoint | None]:
    """The config to run and the checkpoint to continue from (None: a fresh run)."""
    run_dir = Path(config.out)
    found = ckpt.latest_checkpoint(run_dir)
    if found is None:
        return config, None
    if not resume:
        raise PolicyError(
            f"{run_dir} already holds a run (last checkpoint {found.name}); "
            "pass --resume to continue it or choose another --out"
        )
    loaded = ckpt.open_checkpoint(found)
    saved = TrainConfig.from_dict(loaded.meta["train_config"])
    return saved.resumed_with(given), loaded


def load_or_fit_tokenizer(config: TrainConfig, training_set: TrainingSet, preset: str, model_dim_preset: str):
    """A saved tokenizer folder, or an RVQ / FAST tokenizer fitted on this training set's chunks."""
    from policy.tokenizer import load_action_tokenizer, make_action_tokenizer, train_rvq

    path = Path(config.tokenizer).expanduser()
    if config.tokenizer not in TOKENIZER_KINDS:
        if not path.is_dir():
            raise PolicyError(
                f"--tokenizer {config.tokenizer!r} is neither a kind ({', '.join(TOKENIZER_KINDS)}) "
                "nor a saved tokenizer folder"
            )
        return load_action_tokenizer(path)
    chunks, masks = tokenizer_chunks(training_set, seed=config.seed)
    if config.tokenizer == "fast":
        return make_action_tokenizer("fast", actions=chunks, dof_mask=masks)
    tokenizer, _ = train_rvq(
        chunks, steps=config.tokenizer_steps, dof_mask=masks, preset=model_dim_preset, seed=config.seed, progress=False
    )
    return tokenizer


def rvq_preset_for(model_preset: str) -> str:
    """Tiny models get the tiny RVQ tokenizer (CPU tests); real ones the report-sized one."""
    return "tiny" if model_preset == "debug" else "base"


def build_model(
    config: TrainConfig, model_config: WallOSSConfig, resume_from: ckpt.LoadedCheckpoint | None, device: torch.device
) -> WallOSS:
    if resume_from is not None:
        model = WallOSS.from_pretrained(resume_from.model_dir, device=device)
    elif config.init is None:
        model = WallOSS.build(model_config, device=device)
    else:
        model = _init_model(Path(config.init).expanduser(), model_config, device)
    # The run's loss switches win over whatever the loaded config said (fine-tuning with an ablation).
    model.config = config.model_config(model.config)
    if config.freeze_embeddings:  # the LM head is tied to it: both stay
        model.decoder.embed_tokens.weight.requires_grad_(False)
    return model


def _init_model(path: Path, model_config: WallOSSConfig, device: torch.device) -> WallOSS:
    from policy.inference.checkpoint_files import is_run_dir, resolve_checkpoint
    from policy.model.release import is_release_dir

    if _is_train_checkpoint(path) or is_run_dir(path):  # the weights its policy acts with: the average, if kept
        path = resolve_checkpoint(path).model_dir
    meta = path / "config.json"
    if not meta.is_file():
        raise PolicyError(
            f"--init {path} has no config.json: give a WallOSS checkpoint, a released Wall-OSS-0.5 "
            "folder or a Qwen2.5-VL folder"
        )
    if is_release_dir(path):  # released dims; the run's horizon, action codes and losses
        return WallOSS.from_wall_oss(path, model_config, device=device, dtype=torch.float32)
    if "format" in json.loads(meta.read_text()):
        model = WallOSS.from_pretrained(path, device=device)
        _check_compatible(model.config, model_config, path)
        return model
    return WallOSS.from_qwen2_5_vl(path, model_config, device=device)


def _check_compatible(loaded: WallOSSConfig, wanted: WallOSSConfig, path: Path) -> None:
    """The checkpoint must fit this run's data and tokenizer (horizon, action vocabulary)."""
    pairs = {
        "action horizon": (loaded.action.horizon, wanted.action.horizon),
        "action vocabulary": (loaded.action_vocab_size, wanted.action_vocab_size),
        "action tokens": (loaded.num_action_tokens, wanted.num_action_tokens),
    }
    bad = {k: v for k, v in pairs.items() if v[0] != v[1]}
    if bad:
        detail = ", ".join(f"{k} {a} (checkpoint) vs {b} (this run)" for k, (a, b) in bad.items())
        raise PolicyError(
            f"--init {path} does not fit this run: {detail}; reuse its tokenizer with "
            f"--tokenizer {path.parent / TOKENIZER_DIR} or record data at its rate"
        )


def release_start_stats(data: dict[str, NormStats], release: dict[str, NormStats]) -> dict[str, NormStats]:
    """The data's statistics with the release's q01/q99 put in where the widths agree (action: the 26-D
    schema; state: each source of the release's width). The data's valid DoFs are kept."""
    out = dict(data)
    for key, stats in data.items():
        feature = ACTION_FEATURE if key == ACTION_STATS else STATE_FEATURE if key.startswith(STATE_FEATURE) else None
        src = release.get(feature) if feature else None
        if src is not None and src.dim == stats.dim:
            out[key] = NormStats(src.q01, src.q99, stats.valid, stats.count)
    return out


def build_optim(model: WallOSS, config: TrainConfig, info: distributed.DistInfo) -> tuple[TrainOptimizer, list]:
    muon, adamw = optimizer_params(model)
    optim_cfg = OptimConfig(
        lr=config.lr,
        muon_lr=config.lr,
        weight_decay=config.weight_decay,
        max_grad_norm=config.max_grad_norm,
        warmup_steps=config.warmup,
        runtime=distributed.muon_runtime(info),
    )
    optimizer = build_optimizer(muon, adamw, optim_cfg, group=distributed.optimizer_group(info))
    return optimizer, build_schedule(optimizer, optim_cfg, config.steps)


# -- the trainer ----------------------------------------------------------------------------------


@dataclass
class StepResult:
    metrics: dict[str, float]
    seconds: float


class Trainer:
    """Builds everything from a :class:`TrainConfig`, then :meth:`run` trains to ``config.steps``."""

    def __init__(
        self, config: TrainConfig, resume: bool = False, given: dict[str, Any] | None = None, progress: bool = True
    ) -> None:
        self.config, self.resume_from = resolve_run(config, resume, given or {})
        self.info = distributed.init_distributed(self.config.device, self.config.fsdp)
        self.run_dir = Path(self.config.out)
        self.progress = progress and self.info.is_main
        if self.resume_from is not None:
            ckpt.open_checkpoint(self.resume_from.directory, self.info.world_size)  # same world size
        self.start_step = self.resume_from.step if self.resume_from is not None else 0
        if self.info.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if self.resume_from is None:
                truncate_after(self.run_dir / METRICS_FILE, 0)  # lines of a run killed before its first save
            self._write_status("running")
        seed_everything(self.config.seed)  # identical model init on every rank
        try:
            self._setup()
        except BaseException as exc:
            if self.info.is_main:
                self._write_status("failed", error=f"{type(exc).__name__}: {exc}")
            raise

    # -- setup ------------------------------------------------------------------------------------

    def _setup(self) -> None:
        cfg, info = self.config, self.info
        sources = open_sources(cfg.datasets)
        base = WallOSSConfig.preset(cfg.preset).with_fps(common_fps(sources))
        stats = load_stats(self.resume_from.stats_path) if self.resume_from is not None else None
        self.release_init = self._release_init()
        pipeline = PipelineConfig(
            multimodal_ratio=cfg.mm_ratio,
            seed=cfg.seed,
            image_shift=cfg.image_shift,
            epoch_trajectories=epoch_size(sources, info.world_size),
            action_stats=cfg.action_stats,
            action_clip=cfg.action_clip,
            rotation_clip=cfg.rotation_clip,
        )
        if self.release_init is not None and cfg.action_stats == "rows":
            raise PolicyError(
                "--action-stats rows cannot fine-tune a released Wall-OSS-0.5: its layout (and LeRobot's "
                "normaliser reading it) holds one q01/q99 per dimension; use --action-stats pooled"
            )
        self.training_set = TrainingSet(sources, base, pipeline, stats)
        if self.release_init is not None and stats is None and cfg.init_stats == "release":
            self.training_set.stats = release_start_stats(
                self.training_set.stats, read_release_stats(self.release_init)
            )
        self.tokenizer = self._tokenizer(base)
        model_config = cfg.model_config(base.with_action_tokenizer(self.tokenizer))
        model = build_model(cfg, model_config, self.resume_from, info.device)
        if not info.fsdp:
            broadcast_module_(model)
        self.model = distributed.shard_model(model, info)
        self.optimizer, self.schedulers = build_optim(self.model, cfg, info)
        self.hooks = self.optimizer.install_wait_hooks(self.model)
        self.ema = self._ema()
        self.builder = SequenceBuilder.for_model(self.model)  # a released model's own tokenizer, if it has one
        bridge = None
        if cfg.mm_ratio > 0:
            from policy.data.bridge import BridgeGenerator

            bridge = BridgeGenerator(self.model.config)
        dataset = WallDataset(self.training_set, self.builder, self.tokenizer, bridge, info.rank, info.world_size)
        self.stream = BatchStream(dataset, cfg.batch_size)
        # Flow noise / time draws differ per rank (each rank's batch is different data anyway).
        seed_everything(worker_seed(cfg.seed, info.rank, 0))
        if self.resume_from is not None:
            self._restore(self.resume_from)
        self.vl_params = vl_expert_params(self.model)
        self.weights = term_weights(self.model.config.loss)

    def _ema(self) -> WeightEMA | None:
        """The moving average of the weights: rank 0's without FSDP (every rank holds the same whole
        model), each rank's own shard of it with FSDP."""
        if not self.config.ema_decay or not (self.info.is_main or self.info.fsdp):
            return None
        ema = WeightEMA(self.model, self.config.ema_decay)
        if self.resume_from is not None:
            averaged = self.resume_from.averaged_dir
            if averaged is None:
                raise PolicyError(f"checkpoint {self.resume_from.directory} has no averaged weights to resume")
            ema.load_from(WallOSS.from_pretrained(averaged, device=self.info.device), self.resume_from.step)
        return ema

    def _release_init(self) -> Path | None:
        """The released Wall-OSS-0.5 folder this run starts from, if it does."""
        init = Path(self.config.init).expanduser() if self.config.init else None
        return init if init is not None and is_release_dir(init) else None

    def _tokenizer(self, base: WallOSSConfig):
        """Rank 0 fits (or loads) the tokenizer and saves it in the run; the other ranks load that copy."""
        from policy.tokenizer import load_action_tokenizer

        if self.resume_from is not None and self.resume_from.tokenizer_dir is not None:
            return load_action_tokenizer(self.resume_from.tokenizer_dir)
        saved = self.run_dir / TOKENIZER_DIR
        if self.info.is_main:
            tokenizer = self._init_tokenizer(base)
            tokenizer.save(saved)
        distributed.barrier(self.info)
        return load_action_tokenizer(saved) if not self.info.is_main else tokenizer

    def _init_tokenizer(self, base: WallOSSConfig):
        init = Path(self.config.init).expanduser() if self.config.init else None
        if self.config.tokenizer in TOKENIZER_KINDS and init is not None and (init / TOKENIZER_DIR).is_dir():
            from policy.tokenizer import load_action_tokenizer

            return load_action_tokenizer(init / TOKENIZER_DIR)  # fine-tune a trained checkpoint with its own codes
        return load_or_fit_tokenizer(
            self.config, self.training_set, self.config.preset, rvq_preset_for(self.config.preset)
        )

    def _restore(self, loaded: ckpt.LoadedCheckpoint) -> None:
        rank = self.info.rank
        self.optimizer.load_state_dict(loaded.optimizer_state(rank, self.info.device))
        for scheduler, state in zip(self.schedulers, loaded.scheduler_states(), strict=True):
            scheduler.load_state_dict(state)
        self.stream.load_state_dict(loaded.data_state(rank))
        ckpt.set_rng_state(loaded.rng_state(rank))
        if self.info.is_main:
            truncate_after(self.run_dir / METRICS_FILE, loaded.step)

    # -- one step ------------------------------------------------------------------------------

    def train_step(self, step: int) -> StepResult:
        t0 = time.perf_counter()
        batch = next(self.stream).to(self.info.device)
        losses = self.model.compute_loss(batch)
        metrics: dict[str, float] = {}
        every = self.config.grad_share_every
        if every and (step + 1) % every == 0 and not self.info.fsdp:
            metrics.update(gradient_shares(losses, self.weights, self.vl_params))
        losses["loss"].backward()
        self.optimizer.sync_gradients()
        grad_norm = self.optimizer.clip_grad_norm_(self.config.max_grad_norm)
        lrs = [opt.param_groups[0]["lr"] for opt in self.optimizer.optimizers]  # the LRs this step used
        self.optimizer.step()
        for scheduler in self.schedulers:
            scheduler.step()
        if self.ema is not None:
            self.optimizer.finish()  # DMuon's broadcasts of the new weights must land first
            self.ema.update()
        self.optimizer.zero_grad()
        metrics.update({k: float(losses[k].detach()) for k in LOSS_TERMS})
        metrics["grad_norm"] = float(grad_norm)
        metrics = distributed.mean_across(metrics, self.info)
        metrics["muon_lr"], metrics["lr"] = lrs[0], lrs[1]
        return StepResult(metrics, time.perf_counter() - t0)

    # -- checkpoints ------------------------------------------------------------------------------

    def save(self, step: int) -> Path:
        plan = ckpt.SavePlan(self.run_dir, step)
        self.optimizer.finish()  # DMuon broadcasts must land before the weights are written
        if self.info.is_main:
            plan.prepare()
        distributed.barrier(self.info)
        ckpt.save_rank_files(plan.tmp, self.info.rank, self.optimizer.state_dict(), self.stream.state_dict())
        trained, averaged = self._gathered_weights()
        plain = self._plain_copy() if trained is not None else None  # FSDP: one whole model, written twice
        if self.info.is_main:
            ckpt.save_main_files(
                plan.tmp,
                step,
                self.info.world_size,
                lambda directory: self._write_model(self._holding(plain, trained), directory),
                self.schedulers,
                self.config.to_dict(),
                lambda path: save_stats(self.training_set.stats, path),
                self.tokenizer.save,
                {**self.training_set.contract(), "execute_rows": self.config.execute_rows},
                (lambda directory: self._write_averaged(plain, averaged, directory)) if self.ema is not None else None,
            )
        distributed.barrier(self.info)
        final = plan.commit() if self.info.is_main else plan.final
        distributed.barrier(self.info)
        return final

    def _gathered_weights(self) -> tuple[dict[str, torch.Tensor] | None, dict[str, torch.Tensor] | None]:
        """FSDP: the trained and the averaged weights, gathered whole on rank 0 (a collective, so every
        rank calls this). Without FSDP, or on other ranks, (None, None): the model itself is written."""
        if not self.info.fsdp:
            return None, None
        from torch.distributed.checkpoint.state_dict import StateDictOptions, get_model_state_dict

        def gather() -> dict[str, torch.Tensor] | None:
            options = StateDictOptions(full_state_dict=True, cpu_offload=True)
            full = get_model_state_dict(self.model, options=options)
            return full if self.info.is_main else None

        trained = gather()
        if self.ema is None:
            return trained, None
        with self.ema.swapped_into(self.model):
            return trained, gather()

    def _plain_copy(self) -> WallOSS:
        with torch.random.fork_rng(devices=[]):  # building draws init weights: keep the run's noise stream
            plain = WallOSS.build(self.model.config, device="cpu")
        for name in ("text_tokenizer", "release_config", "release_processors", "release_files"):
            setattr(plain, name, getattr(self.model, name, None))  # what a release brought, saved with it
        return plain

    def _holding(self, plain: WallOSS | None, weights: dict[str, torch.Tensor] | None) -> WallOSS:
        """The model to write: this one, or (FSDP) the plain copy loaded with the gathered weights."""
        if plain is None:
            return self.model
        plain.load_state_dict(weights)
        return plain

    def _write_averaged(self, plain: WallOSS | None, weights: dict[str, torch.Tensor] | None, directory: Path) -> None:
        if plain is not None:
            self._write_model(self._holding(plain, weights), directory)
            return
        with self.ema.swapped_into(self.model) as averaged:
            self._write_model(averaged, directory)

    def _write_model(self, model: WallOSS, directory: Path) -> None:
        model.save_pretrained(directory)
        if self.release_init is not None:  # also the release's own layout, for LeRobot's wall_oss_05 loader
            model.save_wall_oss(directory / RELEASE_DIR, stats=self._release_stats())

    def _release_stats(self) -> dict[str, NormStats]:
        stats = self.training_set.stats
        states = sorted(k for k in stats if k.startswith(STATE_FEATURE))
        return {ACTION_FEATURE: stats[ACTION_STATS], **({STATE_FEATURE: stats[states[0]]} if states else {})}

    # -- the loop ---------------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        cfg = self.config
        writer = MetricsWriter(self.run_dir / METRICS_FILE) if self.info.is_main else None
        bar = tqdm(
            total=cfg.steps,
            initial=self.start_step,
            desc="train",
            unit="step",
            disable=not self.progress or not sys.stderr.isatty(),
        )
        last: dict[str, float] = {}
        if self.info.is_main:
            start = f"resuming at step {self.start_step}" if self.start_step else "starting"
            print(
                f"{start}: {cfg.steps} steps of {cfg.strategy} on {', '.join(cfg.datasets)} "
                f"(preset {cfg.preset}, batch {cfg.batch_size} x {self.info.world_size} processes, lr {cfg.lr:g}, "
                f"{self.tokenizer.kind} tokenizer) -> {self.run_dir}",
                flush=True,
            )
        try:
            self.model.train()
            for step in range(self.start_step, cfg.steps):
                result = self.train_step(step)
                done = step + 1
                last = result.metrics
                if writer is not None and (done % cfg.log_every == 0 or done == cfg.steps):
                    samples = cfg.batch_size * self.info.world_size
                    writer.write(
                        {
                            "step": done,
                            "time": time.time(),
                            **result.metrics,
                            "samples_per_s": samples / result.seconds,
                            "step_s": result.seconds,
                        }
                    )
                    self._log_line(done, result)
                if done % cfg.save_every == 0 or done == cfg.steps:
                    self.save(done)
                bar.update(1)
                bar.set_postfix(loss=f"{last['loss']:.4f}", flow=f"{last['flow']:.4f}")
        except BaseException as exc:
            if self.info.is_main:
                self._write_status("failed", error=f"{type(exc).__name__}: {exc}", trace=traceback.format_exc()[-4000:])
            raise
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        summary = {
            "steps": cfg.steps,
            "run_dir": str(self.run_dir),
            "final": last,
            "checkpoint": str(ckpt.latest_checkpoint(self.run_dir)),
        }
        if self.info.is_main:
            self._write_status("done", **summary)
        return summary

    def _log_line(self, step: int, result: StepResult) -> None:
        """A plain line per ~1% of the run for logs that are not a terminal (job log tails)."""
        every = max(1, self.config.steps // 100)
        if step % every and step > 10 and step != self.config.steps:
            return
        m = result.metrics
        print(
            f"step {step}/{self.config.steps} loss {m['loss']:.5f} flow {m['flow']:.5f} "
            f"act_ce {m['act_ce']:.4f} mm_ce {m['mm_ce']:.4f} lr {m['lr']:.3g} grad_norm {m['grad_norm']:.3f}",
            flush=True,
        )

    def _write_status(self, state: str, **extra: Any) -> None:
        ckpt.write_json(self.run_dir / STATUS_FILE, {"state": state, "time": time.time(), **extra})

    def close(self) -> None:
        for hook in getattr(self, "hooks", []):
            hook.remove()
        distributed.shutdown(self.info)


def train(
    config: TrainConfig, resume: bool = False, given: dict[str, Any] | None = None, progress: bool = True
) -> dict[str, Any]:
    """Train (or continue) one run; returns a JSON-able summary."""
    trainer = Trainer(config, resume=resume, given=given, progress=progress)
    try:
        return trainer.run()
    finally:
        trainer.close()


def config_fields() -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(TrainConfig))
