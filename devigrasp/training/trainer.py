"""``devigrasp train teacher|student --config FILE --out DIR``: train the learned policies.

The simulator side of ``learning`` (DESIGN §1: ``learning`` never imports PyBullet): rollout
workers that own a ``GraspTask`` / the Gymnasium env, the classical ``oracle`` as the expert that
labels any visited state, and the training loops over ``learning``'s networks and losses.

Teacher (``kind: teacher``)
    1. ``bc``: DAgger with the ``oracle`` as the expert, on privileged features only (no camera
       rendering). Iteration 0 (β = 1) is plain behaviour cloning on oracle episodes; later
       iterations execute the teacher with probability 1 − β and label its states with the
       oracle run alongside. ``bc.iterations: 1`` is pure BC.
    2. ``ppo``: PPO fine-tuning in ``devigrasp/DeViGrasp-v0`` with the env's documented reward
       (approach −0.5·d, lift increments, +1 per held step, +10 success, −0.02·‖Δa‖₁ action
       rate, −5 failure), a critic warm-up and a decaying BC term toward the oracle's labels on
       the rollout states (``learning.ppo``). A pointer-head teacher's command is not a
       Gaussian's mean: PPO then fine-tunes its two decisions, the gate and the candidate it
       opens on, drawn by ``TeacherPolicy.explore``, with the rest of its outputs anchored to
       the network PPO started from (``learning.ppo.DecisionPPO``; in ``log.csv`` ``loss`` is
       then that anchor loss and ``std`` the decisions' entropy). ``init_checkpoint`` starts
       from a trained checkpoint, e.g. the shipped teacher with ``dagger.iterations: 0``.
Student (``kind: student``)
    ``dagger``: rollouts under the configured degradation (``difficult``), labelled by the
    teacher checkpoint (``labeler: teacher``) or the ``oracle`` (``labeler: oracle``), MSE on
    whole episodes (the GRU runs from a zero state per episode), aggregated, retrained.

``DIR`` gets ``config.json`` (the resolved config), ``log.csv`` (one row per iteration),
``curves.png``, ``<kind>.pt`` + ``<kind>.json`` (the checkpoint, its JSON saying how it was
made), ``state.pt`` / ``state.json`` (to ``--resume``) and ``data/`` (the aggregated episodes,
compressed, so a resumed DAgger keeps its data).

Workers (``rollouts``): ``--workers N`` processes, each owning one world; ``--workers 1`` runs
everything in this process. The run's settings: ``config``.
"""


from __future__ import annotations

import csv
import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from learning.ppo_config import PPOConfig

from .config import KINDS, TrainConfig, load_config, resolve_checkpoint
from .rollouts import WorkerGroup, graspable_objects, _state_bytes


# ------------------------------------------------------------------------------------- logs

LOG_FIELDS = ("time_s", "phase", "iteration", "episodes", "env_steps", "dataset_steps", "beta",
              "success_rate", "mean_return", "mean_length", "loss", "value", "surrogate", "bc",
              "approx_kl", "std", "collect_s", "train_s", "env_steps_per_s", "samples_per_s")


class RunLog:
    def __init__(self, path: Path):
        self.path = path
        new = not path.exists()
        self.f = path.open("a", newline="")
        self.w = csv.DictWriter(self.f, fieldnames=LOG_FIELDS, extrasaction="ignore")
        if new:
            self.w.writeheader()

    def row(self, **kw) -> None:
        self.w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in kw.items()})
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def plot_curves(log_csv: Path, out_png: Path) -> Path | None:
    """Learning curves from ``log.csv``: loss and success rate per phase over env steps."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rows = list(csv.DictReader(log_csv.open()))
    if not rows:
        return None
    fig = Figure(figsize=(9, 3.4), dpi=100)
    FigureCanvasAgg(fig)
    panels = [("loss", "BC / MSE loss (PPO: BC or anchor)", True), ("success_rate", "rollout SR (%)", False),
              ("mean_return", "PPO mean return", False)]
    for j, (key, title, logy) in enumerate(panels):
        ax = fig.add_subplot(1, 3, j + 1)
        for phase in dict.fromkeys(r["phase"] for r in rows):
            pts = [(float(r["env_steps"]), float(r[key])) for r in rows if r["phase"] == phase and r.get(key)]
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, marker="o", ms=3, label=phase)
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("env steps", fontsize=8)
        if logy and any(float(r["loss"]) > 0 for r in rows if r.get("loss")):
            ax.set_yscale("log")
        ax.tick_params(labelsize=7)
        if ax.lines:
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "no PPO phase in this run" if key == "mean_return" else "no data yet",
                    ha="center", va="center", transform=ax.transAxes, fontsize=8, color="0.4")
            ax.set_xticks([])
            ax.set_yticks([])
    fig.tight_layout()
    fig.savefig(out_png)
    return out_png


# ------------------------------------------------------------------------------------ data

def save_episodes(path: Path, episodes: list[dict]) -> None:
    """Episodes as one compressed npz (fields concatenated, lengths kept), written to a
    temporary file and renamed (an interrupt never leaves a truncated file under ``path``)."""
    if not episodes:
        return
    path = Path(path)
    keys = list(episodes[0])
    arrays = {k: np.concatenate([e[k] for e in episodes]) for k in keys}
    arrays["_lengths"] = np.array([len(e["label"]) for e in episodes])
    tmp = path.with_name(path.name + ".part")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def load_episodes(path: Path) -> list[dict]:
    with np.load(path) as z:
        lengths = z["_lengths"]
        cuts = np.cumsum(lengths)[:-1]
        fields = {k: np.split(z[k], cuts) for k in z.files if k != "_lengths"}
    return [{k: fields[k][i] for k in fields} for i in range(len(lengths))]


# -------------------------------------------------------------------------------- training

class Trainer:
    def __init__(self, cfg: TrainConfig, out: Path, workers: int = 1, device: str = "cpu",
                 resume: bool = False, progress: bool = True, command: str | None = None):
        import torch

        from learning import checkpoint as ckpt
        from learning.dagger import Aggregate

        self.cfg, self.out, self.device, self.progress = cfg, Path(out), device, progress
        self.command = command
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "data").mkdir(exist_ok=True)
        state_json = self.out / "state.json"
        if state_json.exists() and not resume:
            raise ValueError(f"{self.out} holds a run already: pass --resume to continue it, or another --out")
        torch.manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        if cfg.init_checkpoint:
            self.net = ckpt.load(resolve_checkpoint(cfg.init_checkpoint), cfg.kind)[0].to(device)
        else:
            model_cfg = dict(cfg.model)
            if cfg.kind == "teacher" and cfg.ppo.iterations:
                model_cfg.setdefault("init_log_std", cfg.ppo.init_log_std)
            teacher = None
            if cfg.pointer_init:
                teacher = ckpt.load(resolve_checkpoint(cfg.pointer_init), "teacher")[0]
                model_cfg["pointer"] = {**teacher.config.to_dict(), **model_cfg["pointer"]}
            self.net = ckpt.build(cfg.kind, model_cfg)
            if teacher is not None:
                from learning.student import init_pointer_from_teacher

                init_pointer_from_teacher(self.net, teacher)
            self.net = self.net.to(device)
        self.model_cfg = self.net.config.to_dict()
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.dagger.learning_rate)
        self.data = Aggregate(cfg.dagger.max_dataset_steps)
        self.state = {"phase": "dagger", "iteration": 0, "env_steps": 0, "episodes": 0, "wall_s": 0.0,
                      "ppo_updates": 0, "bc_coef": cfg.ppo.bc_coef}
        if resume and state_json.exists():
            self._load_state()
            self._extend_finished_run()
        (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
        self.log = RunLog(self.out / "log.csv")
        self.group = WorkerGroup(cfg, workers)
        self.t0 = time.perf_counter() - self.state["wall_s"]

    # -- state ------------------------------------------------------------------------------
    def _save_state(self, extra: dict | None = None) -> None:
        import torch

        self.state["wall_s"] = time.perf_counter() - self.t0
        st = {"model": self.net.state_dict(), "opt": self.opt.state_dict()}
        if getattr(self, "ppo", None) is not None:
            st["ppo_opt"] = self.ppo.opt.state_dict()
            self.state["bc_coef"] = self.ppo.bc_coef
            self.state["ppo_updates"] = self.ppo.updates
        torch.save(st, self.out / "state.pt")
        (self.out / "state.json").write_text(json.dumps({**self.state, **(extra or {})}, indent=2) + "\n")

    def _load_state(self) -> None:
        import torch

        self.state.update(json.loads((self.out / "state.json").read_text()))
        st = torch.load(self.out / "state.pt", map_location=self.device, weights_only=True)
        self.net.load_state_dict(st["model"])
        self.opt.load_state_dict(st["opt"])
        self._ppo_opt_state = st.get("ppo_opt")
        for p in sorted((self.out / "data").glob("iter_*.npz")):
            self.data.extend(load_episodes(p))
        self.rng = np.random.default_rng([self.cfg.seed, self.state["iteration"], self.state["ppo_updates"]])

    def _extend_finished_run(self) -> None:
        """A finished run resumed with a config that asks for more (DAgger iterations before any
        PPO update, or PPO updates) goes on from where it stopped."""
        st, cfg = self.state, self.cfg
        if st["phase"] != "done":
            return
        if st["iteration"] < cfg.dagger.iterations and st["ppo_updates"] == 0:
            st["phase"] = "dagger"
        elif cfg.kind == "teacher" and st["ppo_updates"] < cfg.ppo.iterations:
            st["phase"] = "ppo"

    def _checkpoint(self, figures: dict) -> Path:
        from learning import checkpoint as ckpt

        meta = {"command": self.command, "train_config": self.cfg.to_dict(), "phase": self.state["phase"],
                "dagger_iterations": self.state["iteration"], "ppo_updates": self.state["ppo_updates"],
                "env_steps": self.state["env_steps"], "episodes": self.state["episodes"],
                "dataset_steps": self.data.n_steps, "wall_s": round(time.perf_counter() - self.t0, 1),
                "figures": {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                            for k, v in figures.items()},
                "note": "rollout SR is measured during training (mixture rollouts while beta > 0, exploring ones in PPO); "
                        "bench it with devigrasp bench for the real figure"}
        return ckpt.save(self.out / f"{self.cfg.kind}.pt", self.cfg.kind, self.net, meta)

    # -- loops ------------------------------------------------------------------------------
    def _objects(self) -> list[str]:
        return graspable_objects(self.cfg.objects)

    def _bar(self, total, desc):
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, disable=not self.progress, leave=False, dynamic_ncols=True)

    def run_dagger(self) -> dict:
        from learning.dagger import beta_schedule, train_pointer_student, train_student, train_teacher_bc

        cfg, d = self.cfg, self.cfg.dagger
        objects = self._objects()
        figures = {}
        while self.state["phase"] == "dagger" and self.state["iteration"] < d.iterations:
            it = self.state["iteration"]
            beta = beta_schedule(it, d.beta0, d.decay)
            learner = _state_bytes(self.net) if beta < 1.0 else None
            calls = []
            for k in range(d.episodes):
                seed = cfg.seed_offset + cfg.seed * 1_000_000 + it * 10_000 + k
                obj = objects[int(np.random.default_rng(seed).integers(len(objects)))]
                calls.append(("episode", {"seed": seed, "obj": obj, "beta": beta, "learner": learner,
                                          "model_cfg": self.model_cfg}))
            t0 = time.perf_counter()
            bar = self._bar(d.episodes, f"dagger {it} collect (β={beta:.2f})")
            results = self.group.map(calls, on_result=lambda r, bar=bar: bar.update(1))
            bar.close()
            collect_s = time.perf_counter() - t0
            episodes = [r["episode"] for r in results]
            stats = [r["stats"] for r in results]
            save_episodes(self.out / "data" / f"iter_{it:03d}.npz", episodes)
            self.data.extend(episodes)
            n_steps = sum(s["steps"] for s in stats)
            self.state["env_steps"] += n_steps
            self.state["episodes"] += len(stats)
            t1 = time.perf_counter()
            for g in self.opt.param_groups:
                g["lr"] = d.learning_rate
            self.net.train()
            n_batches = (self.data.n_steps // d.batch + 1) if cfg.kind == "teacher" else math.ceil(len(self.data) / d.batch)
            bar = self._bar(d.epochs * n_batches, f"dagger {it} train")
            samples = [0]

            def on_batch(loss, n, bar=bar, samples=samples):
                samples[0] += n
                bar.update(1)
                bar.set_postfix(loss=f"{loss:.4f}")

            if cfg.kind == "teacher":
                losses = train_teacher_bc(self.net, self.data, self.opt, epochs=d.epochs, batch_size=d.batch,
                                          rng=self.rng, device=self.device, on_batch=on_batch)
            else:
                fit = train_pointer_student if self.net.pointer_net is not None else train_student
                losses = fit(self.net, self.data, self.opt, epochs=d.epochs, batch_episodes=d.batch,
                             rng=self.rng, device=self.device, on_batch=on_batch)
            bar.close()
            self.net.eval()
            train_s = time.perf_counter() - t1
            sr = 100.0 * float(np.mean([s["success"] for s in stats]))
            last = float(np.mean(losses[-max(1, n_batches):])) if losses else float("nan")
            figures = {"dagger_rollout_SR": sr, "dagger_beta": beta, "dagger_loss": last}
            self.log.row(time_s=time.perf_counter() - self.t0, phase="dagger", iteration=it,
                         episodes=self.state["episodes"], env_steps=self.state["env_steps"],
                         dataset_steps=self.data.n_steps, beta=beta, success_rate=sr,
                         mean_length=float(np.mean([s["steps"] for s in stats])), loss=last,
                         collect_s=collect_s, train_s=train_s, env_steps_per_s=n_steps / collect_s,
                         samples_per_s=samples[0] / max(train_s, 1e-9))
            self.state["iteration"] = it + 1
            self._save_state()
            self._checkpoint(figures)
            plot_curves(self.out / "log.csv", self.out / "curves.png")
            print(f"dagger {it}: β={beta:.2f} rollout SR {sr:.0f}% over {len(stats)} episodes, "
                  f"loss {last:.4f}, dataset {self.data.n_steps} steps, collect {collect_s:.0f} s "
                  f"({n_steps / collect_s:.1f} env steps/s), train {train_s:.0f} s", flush=True)
        if self.state["phase"] == "dagger":
            self.state["phase"] = "ppo" if (cfg.kind == "teacher" and cfg.ppo.iterations) else "done"
            self._save_state()
        return figures

    def run_ppo(self) -> dict:
        import torch

        from learning.ppo import PPO, DecisionPPO, gae

        cfg, p = self.cfg, self.cfg.ppo
        pc = PPOConfig(**{k: getattr(p, k) for k in PPOConfig.__dataclass_fields__})  # drop train-only fields
        gen = torch.Generator().manual_seed(cfg.seed)
        pointer = self.net.config.head == "pointer"
        if pointer:
            # PPO on the pointer head's decisions, anchored to the network PPO started from
            # (kept in ppo_ref.pt so that --resume anchors to the same one)
            from learning import checkpoint as ckpt

            ref_path = self.out / "ppo_ref.pt"
            if not ref_path.exists():
                ckpt.save(ref_path, "teacher", self.net, {"note": "the network PPO fine-tuning started from"})
            self.ppo = DecisionPPO(self.net, ckpt.load(ref_path, "teacher")[0].to(self.device), pc, gen)
        else:
            self.ppo = PPO(self.net, pc, gen)
        self.ppo.updates = self.state["ppo_updates"]
        self.ppo.bc_coef = self.state["bc_coef"]
        if getattr(self, "_ppo_opt_state", None):
            self.ppo.opt.load_state_dict(self._ppo_opt_state)
        if self.state["ppo_updates"] == 0 and not pointer:
            with torch.no_grad():
                self.net.log_std.fill_(p.init_log_std)
        figures, recent = {}, []
        bar = self._bar(p.iterations, "ppo")
        bar.update(self.state["ppo_updates"])
        while self.state["ppo_updates"] < p.iterations:
            t0 = time.perf_counter()
            state = _state_bytes(self.net)
            chunks = self.group.each("ppo_chunk", [{"state": state, "model_cfg": self.model_cfg,
                                                    "T": p.steps_per_worker,
                                                    "start": self.state["ppo_updates"]}] * self.group.n)
            collect_s = time.perf_counter() - t0
            t1 = time.perf_counter()

            def cat(key, chunks=chunks):
                return np.stack([c[key] for c in chunks], axis=1)  # (T, E)

            adv, ret = gae(cat("rewards"), cat("values"), cat("dones"), np.array([c["last_value"] for c in chunks]),
                           p.gamma, p.lam, cat("timeouts"), cat("timeout_values"))
            T, E = adv.shape

            def flat(a, T=T, E=E):
                return torch.from_numpy(np.ascontiguousarray(a.reshape(T * E, *a.shape[2:]))).to(self.device)

            obs = {k: flat(np.stack([c["obs"][k] for c in chunks], axis=1)) for k in chunks[0]["obs"]}
            batch = {"obs": obs, "logp": flat(cat("logp")), "values": flat(cat("values")),
                     "advantages": flat(adv), "returns": flat(ret)}
            if not pointer:
                batch.update(actions=flat(cat("actions")), labels=flat(cat("labels")))
            self.net.train()
            stats = self.ppo.update(batch)
            self.net.eval()
            train_s = time.perf_counter() - t1
            finished = [f for c in chunks for f in c["finished"]]
            recent = (recent + finished)[-50:]
            self.state["ppo_updates"] = self.ppo.updates
            self.state["env_steps"] += T * E
            self.state["episodes"] += len(finished)
            sr = 100.0 * float(np.mean([f["success"] for f in recent])) if recent else float("nan")
            mret = float(np.mean([f["return"] for f in recent])) if recent else float("nan")
            figures = {"ppo_recent_SR": sr, "ppo_recent_return": mret, "ppo_recent_episodes": len(recent)}
            self.log.row(time_s=time.perf_counter() - self.t0, phase="ppo", iteration=self.ppo.updates,
                         episodes=self.state["episodes"], env_steps=self.state["env_steps"], success_rate=sr,
                         mean_return=mret, mean_length=float(np.mean([f["steps"] for f in recent])) if recent else "",
                         loss=stats.get("bc", stats.get("anchor", float("nan"))), value=stats["value"],
                         surrogate=stats["surrogate"],
                         bc=stats.get("bc", ""), approx_kl=stats["approx_kl"], std=stats["std"],
                         collect_s=collect_s, train_s=train_s, env_steps_per_s=T * E / collect_s,
                         samples_per_s=T * E * p.epochs / max(train_s, 1e-9))
            bar.update(1)
            bar.set_postfix(SR=f"{sr:.0f}", ret=f"{mret:.1f}")
            if self.ppo.updates % 5 == 0 or self.ppo.updates == p.iterations:
                self._save_state()
                self._checkpoint(figures)
                plot_curves(self.out / "log.csv", self.out / "curves.png")
        bar.close()
        self.state["phase"] = "done"
        self._save_state()
        return figures

    def run(self) -> Path:
        try:
            figures = self.run_dagger()
            if self.state["phase"] == "ppo":
                figures.update(self.run_ppo())
            path = self._checkpoint(figures)
            plot_curves(self.out / "log.csv", self.out / "curves.png")
            return path
        finally:
            self.group.close()
            self.log.close()


# --------------------------------------------------------------------------------------- CLI

def add_arguments(p) -> None:
    p.add_argument("kind", choices=(*KINDS, "tma"),
                   help="which model to train (tma: the pose-measurement fusion, on recorded sequences)")
    p.add_argument("--config", required=True, help="JSON training config (see configs/)")
    p.add_argument("--out", required=True, help="output folder (checkpoint, log.csv, curves.png)")
    p.add_argument("--workers", type=int, default=1, help="rollout processes (1: in this process)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="device of the gradient steps")
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def main(args) -> int:
    try:
        import torch
    except ImportError:
        print("devigrasp train needs torch: pip install -e '.[learn]'", file=sys.stderr)
        return 2
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda but torch sees no CUDA device")
    if args.kind == "tma":
        return _train_tma(args)
    cfg = load_config(args.config, args.kind)
    if args.workers < 1:
        raise ValueError("--workers must be >= 1")
    command = (f"devigrasp train {args.kind} --config {args.config} --out {args.out} "
               f"--workers {args.workers} --device {args.device}" + (" --resume" if args.resume else ""))
    trainer = Trainer(cfg, Path(args.out), workers=args.workers, device=args.device, resume=args.resume,
                      progress=not args.no_progress, command=command)
    path = trainer.run()
    print(f"wrote {path} (+ {Path(path).with_suffix('.json').name}), {Path(args.out) / 'log.csv'}, "
          f"{Path(args.out) / 'curves.png'}")
    return 0


def _train_tma(args) -> int:
    """``devigrasp train tma``: supervised, on recorded measurement sequences (``learning.tma_train``)."""
    from learning.tma_train import TmaTrainConfig, train

    cfg = TmaTrainConfig.load(args.config)
    command = f"devigrasp train tma --config {args.config} --out {args.out}" + (" --resume" if args.resume else "")

    def progress(row):
        if not args.no_progress:
            print(f"epoch {row['epoch']}: train {row['train_loss']:.3f} val {row['val_loss']:.3f} "
                  f"pos median {row['val_pos_med_mm']:.1f} mm (estimator {row['val_est_med_mm']:.1f}, newest "
                  f"{row['val_newest_med_mm']:.1f}) yaw {row['val_yaw_deg']:.1f} deg", file=sys.stderr, flush=True)

    path = train(cfg, Path(args.out), resume=args.resume, root=Path(__file__).resolve().parents[2],
                 command=command, progress=progress)
    out = Path(args.out)
    print(f"wrote {path} (+ {path.name}.json), {out / 'tma.pt'}, {out / 'log.csv'}, {out / 'curves.png'}, "
          f"{out / 'eval.md'}")
    return 0

