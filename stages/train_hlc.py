"""``pake train-hlc``: PPO in the KNF latent space, with the LLC fine-tuned alongside (Sec. III-D).

Schedule (documented choice: alternating phases): each phase first fine-tunes the LLC for
``llc_steps`` env steps with the current HLC frozen inside the system env (none yet: z = 0), then
trains the HLC for ``hlc_steps`` with that LLC frozen inside — "both controllers designed to
collaboratively achieve the same goal". LLC first because the pretrained LLC has seen only arm
targets near the home posture (Sec. III-C.1) and falls often under the KNF's whole-workspace
references; the HLC learns on an LLC that has adapted to them, and the last half-phase leaves
the HLC trained against the final LLC. ``order`` swaps the two. The artifact holds the HLC
(``hlc/``) and the fine-tuned LLC (``llc/``).

``ablation=true`` is the paper's (−)HLC (Sec. IV-B): stage 3 without an HLC. Only the LLC
half-phases run, at z = 0, with the same LLC budget PAKE's LLC gets; the artifact holds ``llc/``
only, and ``pake evaluate`` runs it at z = 0. With ``ablation_latent="search"`` (not the paper's)
they run at the latent search's z instead (pake/hlc/latent_search.py), and the artifact is
evaluated as the ``Latent search`` method.

With ``--ablation`` (what ``make hlc`` passes) stage 3 is the (−)HLC run followed by the HLC:
the LLC that run fine-tuned at z = 0 (the same phases × llc_steps) is frozen and only the HLC
half-phases run on it. PAKE, HLC-small and (−)HLC then share one fine-tuned LLC, so what Table I
sets between them is the HLC's contribution alone, and the LLC fine-tuning is paid once instead
of once per HLC (documented departure: the paper fine-tunes the LLC alongside the HLC;
docs/hlc.md).

Exploration: the HLC starts where (−)HLC stands. Its action layer starts at zero, so its initial
mean action is 0 in every state, i.e. z = 0 (PyTorch's default init gave a state-dependent
latent of rms ≈ 0.11, which made the untrained HLC worse than z = 0), and its initial std is
small (``hlc_ppo.log_std_init``) with no entropy bonus to grow it: an exploration of std 0.61 in
action space (latent std ≈ 0.37) shook the arm enough to raise the LLC's falls from 38 % to
50–56 %. With ``validation_episodes`` the artifact keeps the best of z = 0 and the HLC after each
phase on held-out episodes (pake/hlc/selection.py), so on those episodes it never ends worse
than where it started. Rerunning the same command continues after the last finished half-phase (with or
without ``--resume``; only ``--force`` starts over).
"""

from __future__ import annotations

import functools
import json
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import torch

from pake import ranges
from pake.artifacts import Artifact, ArtifactStore
from pake.artifacts.atomic import recover_dir, remove_dir, swap_dir, write_atomic
from pake.artifacts.store import is_optional
from pake.config import added_field, from_dict, to_dict
from pake.errors import PakeError
from pake.eval.episodes import EPISODE_S, SETTLE_S
from pake.hlc import selection
from pake.hlc.env import HLCEnvConfig, SystemEnv, env_latent_search
from pake.llc.env import LLCEnvConfig
from pake.rl.callbacks import CHECKPOINT_DIR, curve_rows, load_checkpoint_state, truncate_curve
from pake.rl.frozen import FrozenPolicy
from pake.rl.policy_io import POLICY_FILES, POLICY_JSON, TRAINING_TENSORS, save_policy, zero_action_mean
from pake.rl.ppo_config import PPOConfig
from pake.rl.training import PPORunner, RunOutput, build_model, make_vec_env, resume_model
from pake.robot import DEFAULT_SPEC, load_spec
from stages.common import StageOptions, StageRun, resolve_config
from stages.policy_stage import commit, open_run

KIND = "hlc"
# HLC-large is the paper's network (same as the LLC, Sec. III-D.1); HLC-small a quarter of it.
SIZES = {"large": ((256, 128), (512, 256, 128)), "small": ((128, 64), (256, 128, 64))}
STATE_FILE = "phase_state.json"
CANDIDATES_DIR = "candidates"  # the best validated candidate so far (its hlc/ and llc/)
HLC_LOG_STD_INIT = -2.0


@dataclass
class HLCTrainConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    size: Literal["large", "small"] = "large"
    env: HLCEnvConfig = field(default_factory=HLCEnvConfig)
    phases: int = 4
    hlc_steps: int = 2_000_000  # per phase
    llc_steps: int = 1_000_000  # per phase; 0: the LLC is not fine-tuned (an HLC-only run, for comparing HLC designs)
    order: tuple[str, str] = ("llc", "hlc")  # which controller trains first in each phase
    # (−)HLC: stage 3 with no HLC, the LLC fine-tuned at z = 0 for the same budget (Sec. IV-B).
    ablation: bool = added_field(False)
    # What the (−)HLC run's LLC is fine-tuned at: z = 0 (the paper's ablation) or, not the paper's,
    # the latent search's z for each EE target (env.latent_search; pake/hlc/latent_search.py).
    ablation_latent: Literal["zero", "search"] = added_field("zero")
    # Validation episodes per candidate HLC (z = 0 and each phase's; pake/hlc/selection.py):
    # the artifact keeps the best. 0 keeps the last HLC, PPO's result.
    validation_episodes: int = added_field(0)
    validation_seed: int = added_field(selection.VALIDATION_SEED)
    # The validation episodes' clock: Table I's (6 s, scored after 2 s); shorter at the smoke profile.
    validation_episode_s: float = added_field(EPISODE_S)
    validation_settle_s: float = added_field(SETTLE_S)
    # Initial std e^-2 = 0.14 in action space, latent std ≈ 0.09: small next to the KNF's latent
    # scale 0.7, so the untrained HLC behaves like z = 0 (see the module docstring).
    hlc_ppo: PPOConfig = field(default_factory=lambda: PPOConfig(log_std_init=HLC_LOG_STD_INIT, ent_coef=0.0))
    llc_ppo: PPOConfig = field(  # γ as in the LLC's pretraining (100 Hz)
        default_factory=lambda: PPOConfig(learning_rate=1e-4, lr_final=5e-5, ent_coef=0.0, gamma=0.995)
    )

    def validate(self) -> None:
        if sorted(self.order) != ["hlc", "llc"]:
            raise PakeError(f"order={list(self.order)}: expected 'hlc' and 'llc', once each")
        if self.phases <= 0:
            raise PakeError(f"phases={self.phases}: expected at least 1")
        if self.hlc_steps < 1 or self.llc_steps < 0:
            raise PakeError(f"hlc_steps={self.hlc_steps}, llc_steps={self.llc_steps}: expected ≥ 1 and ≥ 0")
        if self.validation_episodes < 0:
            raise PakeError(f"validation_episodes={self.validation_episodes}: expected ≥ 0 (0: keep the last HLC)")
        if self.validation_seed != selection.VALIDATION_SEED and not self.validation_episodes:
            raise PakeError(f"validation_seed={self.validation_seed} with validation_episodes=0: nothing is validated")
        ranges.positive("validation_episode_s", self.validation_episode_s)
        ranges.between("validation_settle_s", self.validation_settle_s, 0.0, self.validation_episode_s, high_open=True)
        if self.ablation and self.validation_episodes:
            raise PakeError("validation_episodes with ablation=true: the (−)HLC run has no HLC to select")
        if self.ablation_latent != "zero" and not self.ablation:
            raise PakeError(
                f"ablation_latent={self.ablation_latent!r} without ablation=true: only the (−)HLC run has no HLC"
            )
        if self.ablation and self.env.hlc_prior != "zero":
            raise PakeError(
                f"env.hlc_prior={self.env.hlc_prior!r} with ablation=true: the (−)HLC run has no HLC to act around"
                " the search (ablation_latent=search fine-tunes its LLC at the searched latents)"
            )
        if self.ablation and self.llc_steps == 0:
            raise PakeError(
                "llc_steps=0 with ablation=true: the (−)HLC run fine-tunes only the LLC, it would train nothing"
            )

    def parts(self, after_ablation: bool = False) -> tuple[str, ...]:
        """The half-phases of each phase, in order: the (−)HLC ablation has no HLC ones, an
        HLC-only run (llc_steps = 0) and one after the ablation (``--ablation``) no LLC ones."""
        if self.ablation:
            return ("llc",)
        if after_ablation:
            return ("hlc",)
        return tuple(p for p in self.order if p == "hlc" or self.llc_steps > 0)


_SMOKE_PPO = {"n_envs": 2, "n_workers": 0, "n_steps": 64, "batch_size": 64, "n_epochs": 2, "checkpoint_every": 1}
PROFILES = {
    "smoke": {
        "phases": 1,
        "hlc_steps": 128,
        "llc_steps": 128,
        "env.llc.episode_s": 0.5,
        "env.llc.settle_s": 0.1,
        "validation_episode_s": 1.0,  # pake evaluate's smoke clock
        "validation_settle_s": 0.3,
        **{f"hlc_ppo.{k}": v for k, v in _SMOKE_PPO.items()},
        **{f"llc_ppo.{k}": v for k, v in _SMOKE_PPO.items()},
    },
    # The paper spends ≈ 1/9 of the LLC's budget here (1 B vs 9 B steps, Sec. IV-A); the local
    # LLC had 26 M when this was sized (32 M now), so ≈ 3 M learner steps: 2 × (1 M LLC + 0.75 M
    # HLC) (5 M simulation steps).
    # The LLC's share is larger than the paper's: adapting to the KNF's references is what the
    # pretrained LLC lacks most (see the module docstring). Double-buffered rollouts: the
    # Table I run (docs/evaluate.md) used them, though in this stage they measured ≈ 9 % slower (docs/benchmarks.md).
    "local": {
        "phases": 2,
        "hlc_steps": 750_000,
        "llc_steps": 1_000_000,
        "hlc_ppo.overlap": True,
        "llc_ppo.overlap": True,
    },
    # The paper: ≈ 1 B env steps for HLC training + LLC fine-tuning (Sec. IV-A). HLC steps are
    # env.decimation = 2 simulation steps each: 20 × (15 M + 2 × 17.5 M) = 1.0 B.
    "paper": {"phases": 20, "hlc_steps": 17_500_000, "llc_steps": 15_000_000},
}


def simulation_steps(cfg: HLCTrainConfig) -> int:
    """Stage 3's budget in simulation (LLC) steps: an HLC step is ``env.decimation`` of them.
    After the ablation, the (−)HLC run's LLC fine-tuning is part of it."""
    hlc = 0 if cfg.ablation else cfg.hlc_steps * cfg.env.decimation
    return cfg.phases * (hlc + cfg.llc_steps)


def make_system_env(
    robot: str,
    cfg: HLCEnvConfig,
    knf_ref: str,
    knf_root: str,
    llc_dir: str | None,
    hlc_dir: str | None,
    learner: str,
    index: int | list[int],
    search: bool = False,
) -> SystemEnv:
    """The system env of vector-env slot ``index``, or one batched system env holding the slots
    in the list ``index`` (a worker's envs; see pake.rl.vec_env); ``search``: z from the latent
    search where no HLC chooses it (with ``env.hlc_prior="search"`` the search is built anyway,
    for the HLC to act around)."""
    from pake.knf.decode import Knf

    spec = load_spec(robot)
    knf = Knf.load(knf_ref, knf_root, spec)
    llc = FrozenPolicy.load(llc_dir) if llc_dir else None
    hlc = FrozenPolicy.load(hlc_dir) if hlc_dir else None
    n = len(index) if isinstance(index, list) else 1
    # The (−)HLC run's LLC half-phases search with ablation_latent="search", every env of a run
    # whose HLC acts around the search (env.hlc_prior); SystemEnv refuses a search beside any other HLC.
    with_search = search or cfg.hlc_prior == "search"
    latent_search = env_latent_search(spec, cfg, knf) if with_search else None
    return SystemEnv(
        spec, cfg, knf, llc_policy=llc, hlc_policy=hlc, learner=learner, num_envs=n, latent_search=latent_search
    )


# LLC env settings that define what the pretrained LLC observes and how its actions act.
LLC_INTERFACE = ("obs", "world", "action_scale", "action_clip")


def check_llc_env(env: LLCEnvConfig, llc_art: Artifact) -> None:
    """Refuse an HLC env whose LLC interface differs from the one the LLC was trained with."""
    ours, theirs = to_dict(env), llc_art.config["env"]
    bad = [k for k in LLC_INTERFACE if ours[k] != theirs.get(k)]
    if bad:
        raise PakeError(
            f"artifact {llc_art.path}: trained with other env.{bad[0]} settings than env.llc.{bad[0]} here "
            f"(set them equal with --set env.llc.{bad[0]}.…)"
        )


# Config the (−)HLC run shares with a run after it: the LLC it fine-tuned is this run's.
ABLATION_SHARED = ("robot", "phases", "llc_steps", "llc_ppo")
# Shape only the HLC's side: its reward, and the latent its actions are added to (an --ablation
# run fine-tunes no LLC, so the (−)HLC's LLC stays the one fine-tuned at z = 0).
HLC_ONLY_ENV = ("latent_penalty", "hlc_prior", "latent_search")


def check_ablation(cfg: HLCTrainConfig, abl: Artifact, inputs: dict[str, Artifact]) -> None:
    """Refuse an ``--ablation`` artifact whose LLC is not the one this run's stage 3 would have
    fine-tuned: a (−)HLC run of the same KNF, LLC, LLC budget and system env."""
    where = f"--ablation {abl.id}"
    if not abl.config.get("ablation"):
        raise PakeError(f"{where}: not a (−)HLC run (trained without ablation=true)")
    if abl.config.get("ablation_latent", "zero") != "zero":
        raise PakeError(
            f"{where}: its LLC was fine-tuned at the latent search's z (ablation_latent=search), not at z = 0"
        )
    for name, art in inputs.items():
        theirs = abl.manifest.get("inputs", {}).get(name, {}).get("id")
        if theirs != art.id:
            raise PakeError(f"{where}: trained on {name} {theirs}, this run's {name} is {art.id}")
    ours = json.loads(json.dumps(to_dict(cfg)))  # as the manifest holds it (tuples as lists)
    # A manifest leaves out fields added since at their defaults: compare both configs as this
    # code reads them, defaults filled in.
    theirs = json.loads(json.dumps(to_dict(from_dict(HLCTrainConfig, abl.config, source=f"{where} config:"))))
    env_theirs = {k: v for k, v in theirs["env"].items() if k not in HLC_ONLY_ENV}
    env_ours = {k: v for k, v in ours["env"].items() if k not in HLC_ONLY_ENV}
    env_bad = sorted(k for k in env_theirs.keys() | env_ours.keys() if env_theirs.get(k) != env_ours.get(k))
    bad = [k for k in ABLATION_SHARED if theirs[k] != ours[k]] + [f"env.{k}" for k in env_bad]
    if bad:
        raise PakeError(
            f"{where}: trained with other {bad[0]} settings than this run (set them equal with --set {bad[0]}=…)"
        )


def _state(root: Path) -> dict:
    """The finished half-phases (written atomically, so a readable file is a whole one)."""
    try:
        return json.loads((root / STATE_FILE).read_text())
    except FileNotFoundError:
        return {"done": []}
    except json.JSONDecodeError:
        raise PakeError(f"{root / STATE_FILE}: not valid JSON; --force starts the HLC training over") from None


def _save_policy(model, venv, directory: Path) -> None:
    """Policy + normaliser into ``directory``, replaced as a whole (a crash keeps the old set)."""
    tmp = directory.with_name(directory.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    save_policy(model, venv, tmp, training=True)
    swap_dir(tmp, directory)


def _half_phase(cfg: HLCTrainConfig, stage: StageRun, root: Path, state: dict, phase: int, part: str, env_fn,
                progress) -> dict:  # fmt: skip
    """Train ``part`` ("llc" or "hlc") of ``phase`` with the other frozen inside, from its own
    checkpoint if a killed run left one (every ``checkpoint_every`` PPO iterations), and record
    it as done in ``state``. Returns the episode statistics it ended with."""
    key = f"{phase}:{part}"
    hlc_dir, llc_dir, ck = root / "hlc", root / "llc", root / CHECKPOINT_DIR
    p = cfg.hlc_ppo if part == "hlc" else cfg.llc_ppo
    steps = cfg.hlc_steps if part == "hlc" else cfg.llc_steps
    seed = cfg.seed + 7919 * phase + (part == "llc")  # fresh episodes every half-phase
    has_hlc = (hlc_dir / POLICY_JSON).is_file()
    if part == "hlc":
        fn = functools.partial(env_fn, str(llc_dir), None, "hlc")
    else:
        fn = functools.partial(env_fn, None, str(hlc_dir) if has_hlc else None, "llc")
    curve = root / f"learning_curve_{part}.csv"
    saved = load_checkpoint_state(root)
    resumed = saved is not None and saved.get("half_phase") == key and saved["num_timesteps"] <= steps
    if not resumed:
        remove_dir(ck)  # another half-phase's: never continued by this one
        saved = None
    done = int(saved["num_timesteps"]) if saved else 0
    # No curve keeps rows a killed run appended past what it recorded: this half-phase's past the
    # checkpoint it continues from, the other controller's past its last finished half-phase.
    rows = state.get("curve_rows", {})
    truncate_curve(curve, done, after_row=rows.get(part, 0))
    for other in {"llc", "hlc"} - {part}:
        truncate_curve(root / f"learning_curve_{other}.csv", -1, after_row=rows.get(other, 0))
    stage.log(
        f"phase {phase + 1}/{cfg.phases}: training the {part.upper()} for {steps:,} steps"
        + (f", continuing from its checkpoint at {done:,}" if saved else "")
    )
    venv = make_vec_env(fn, p, seed, batch_fn=fn)
    try:
        if saved:
            model = resume_model(ck, venv, root / "tb", p, cfg.seed)
        elif part == "llc" or has_hlc:
            model = resume_model(llc_dir if part == "llc" else hlc_dir, venv, root / "tb", p, cfg.seed)
        else:
            model = build_model(p, cfg.seed, venv, root / "tb", zero_mean=True)  # z = 0 in every state
        out = RunOutput(root, progress, log=stage.log, curve=curve.name, checkpoint_tag={"half_phase": key})
        runner = PPORunner(model, p, out, "hlc_episode", wall_s0=float(saved["wall_s"]) if saved else 0.0)
        cb = runner.learn(
            steps - done, f"phase{phase + 1}-{part}", seed=seed + done, continues=bool(saved), total=steps
        )
        _save_policy(model, venv, hlc_dir if part == "hlc" else llc_dir)
    finally:
        venv.close()
    state["done"].append(key)
    state["wall_s"] = state.get("wall_s", 0.0) + cb.wall_s
    state.setdefault("curve_rows", {})[part] = curve_rows(curve)
    write_atomic(root / STATE_FILE, json.dumps(state))
    return cb.summary()


def _validate(cfg: HLCTrainConfig, stage: StageRun, root: Path, state: dict, spec, knf_path: str, store_root: str,
              key: str) -> None:  # fmt: skip
    """Score candidate ``key`` (START: z = 0 on the current LLC; else the HLC and LLC as the
    phase ``key`` left them) once on the validation episodes. The best so far is copied to
    ``candidates/<key>`` before the state names it, and the one it replaces is removed only after,
    so a crash anywhere leaves the kept candidate's files whole."""
    if not cfg.validation_episodes:
        return  # the state (an artifact file) stays as without validation
    sel = state.setdefault("selection", {"scores": {}, "kept": None})
    if key in sel["scores"]:
        return
    episodes = selection.ValidationEpisodes(
        cfg.validation_seed, cfg.validation_episodes, cfg.validation_episode_s, cfg.validation_settle_s
    )
    at_zero = key == selection.START
    stage.log(f"validating {selection.label(key, cfg.env)} on {episodes.episodes} episodes")
    got = selection.validate(
        episodes, spec, cfg.env, root, knf_path, store_root, at_zero, max(1, cfg.hlc_ppo.n_workers)
    )
    torch.set_num_threads(cfg.hlc_ppo.torch_threads)  # an in-process validation ran on one thread
    kept = sel["kept"]
    if kept is None or selection.better(got, sel["scores"][kept]):
        tmp = _candidate_dir(root, f".tmp-{key}")
        remove_dir(tmp)
        for part in ("llc",) if at_zero else ("llc", "hlc"):
            shutil.copytree(root / part, tmp / part)
        swap_dir(tmp, _candidate_dir(root, key))
        sel["kept"] = key
    sel["scores"][key] = got
    write_atomic(root / STATE_FILE, json.dumps(state))
    for old in (root / CANDIDATES_DIR).iterdir():  # the candidates it beat, and crashed copies
        if old != _candidate_dir(root, sel["kept"]):
            remove_dir(old)
    stage.log(
        f"{selection.label(key, cfg.env)}: success {got['success_rate']:.1%}, falls {got['fall_rate']:.1%}, "
        f"position {got['ee_pos']:.4f} m, orientation {got['ee_ori']:.4f} rad; "
        f"kept: {selection.label(sel['kept'], cfg.env)}"
    )


def _candidate_dir(root: Path, key: str) -> Path:
    return root / CANDIDATES_DIR / key.replace(":", "-").replace(" ", "-")


def _keep_selected(stage: StageRun, root: Path, state: dict, env: HLCEnvConfig) -> None:
    """Put the best validated candidate in ``hlc/`` and ``llc/``: its LLC, and its HLC or, for
    z = 0, the last HLC with its action layer at zero (deterministic action 0 in every state).
    Done once (``applied`` in the state); the candidates leave the run directory after."""
    sel = state["selection"]
    if not sel.get("applied"):
        kept = _candidate_dir(root, sel["kept"])
        recover_dir(kept)
        stage.log(f"keeping {selection.label(sel['kept'], env)} (validation: {sel['scores'][sel['kept']]})")
        for part in ("llc", "hlc"):
            if (kept / part).is_dir():
                tmp = root / f"{part}.tmp"
                remove_dir(tmp)
                shutil.copytree(kept / part, tmp)
                swap_dir(tmp, root / part)
        if sel["kept"] == selection.START:
            zero_action_mean(root / "hlc")
        sel["applied"] = True
        write_atomic(root / STATE_FILE, json.dumps(state))
    remove_dir(root / CANDIDATES_DIR)


def run(
    opts: StageOptions, knf_ref: str, llc_ref: str, resume: bool = False, ablation_ref: str | None = None
) -> Artifact:
    """Train the HLC with LLC fine-tuning in phases, or on the LLC of the (−)HLC run
    ``ablation_ref``. ``resume`` (the CLI's --resume) changes
    nothing: every rerun continues after the last finished half-phase."""
    cfg: HLCTrainConfig = resolve_config(HLCTrainConfig, PROFILES, opts)
    spec = load_spec(cfg.robot)
    store = ArtifactStore(opts.artifacts_dir)
    knf_art = store.load(knf_ref, "knf", robot_hash=spec.kinematic_hash)
    llc_art = store.load(llc_ref, "llc", robot_hash=spec.hash)
    cfg.hlc_ppo.pi, cfg.hlc_ppo.vf = SIZES[cfg.size]
    check_llc_env(cfg.env.llc, llc_art)
    inputs = {"knf": knf_art, "llc": llc_art}
    if ablation_ref is not None:
        if cfg.ablation:
            raise PakeError(f"--ablation {ablation_ref} with ablation=true: a (−)HLC run fine-tunes its own LLC")
        abl_art = store.load(ablation_ref, KIND, robot_hash=spec.hash)
        check_ablation(cfg, abl_art, inputs)
        inputs["ablation"] = abl_art
    stage = StageRun(KIND, cfg, opts, inputs=inputs)
    if (done := stage.existing() or stage.shipped()) is not None:
        stage.console.print(f"[green]hlc {stage.id} is up to date[/] ({done.path}); --force retrains it")
        return done
    # A rerun continues after the last finished half-phase whatever the flags; only --force starts over.
    root = open_run(stage, started=lambda r: bool(_state(r)["done"]))
    state = _state(root)
    if state["done"]:
        stage.log(f"half-phases done: {state['done']}")
    hlc_dir, llc_dir = root / "hlc", root / "llc"
    for d in (hlc_dir, llc_dir):  # a run killed mid-swap left the last saved set aside
        recover_dir(d)
    if not llc_dir.exists() or not state["done"]:  # the LLC stage 3 starts from
        start = inputs["ablation"].path / "llc" if "ablation" in inputs else llc_art.path
        remove_dir(llc_dir)
        llc_dir.mkdir()
        for name in (*POLICY_FILES, TRAINING_TENSORS):
            if not is_optional(name) or (start / name).is_file():  # a shipped (−)HLC may be inference-only
                shutil.copy2(start / name, llc_dir / name)
    torch.set_num_threads(cfg.hlc_ppo.torch_threads)
    env_fn = functools.partial(
        make_system_env, cfg.robot, cfg.env, str(knf_art.path), str(store.root), search=cfg.ablation_latent == "search"
    )
    summaries: dict[str, dict] = {}
    validate = functools.partial(_validate, cfg, stage, root, state, spec, str(knf_art.path), str(store.root))
    with stage.progress() as progress:
        for phase in range(cfg.phases):
            for part in cfg.parts(after_ablation="ablation" in inputs):
                if part == "hlc":
                    validate(selection.START)  # z = 0 on the LLC the first HLC half-phase starts on
                if f"{phase}:{part}" not in state["done"]:
                    summaries[part] = _half_phase(cfg, stage, root, state, phase, part, env_fn, progress)
            validate(f"phase {phase + 1}")  # the HLC and LLC this phase leaves
    if cfg.validation_episodes:
        _keep_selected(stage, root, state, cfg.env)
    metrics = {
        # HLC steps are ``decimation`` LLC steps each; counted here in LLC (simulation) steps.
        "env_steps": simulation_steps(cfg),
        "wall_s": round(state.get("wall_s", 0.0), 1),
        "size": "none (ablation)" if cfg.ablation else cfg.size,
        "hlc": summaries.get("hlc", {}),
        "llc_finetune": summaries.get("llc", {}),
        **({"selection": state["selection"]} if cfg.validation_episodes else {}),
    }
    rows = {f"hlc {k}": v for k, v in metrics["hlc"].items() if k.startswith("err_")}
    return commit(stage, root, metrics, "train-hlc", rows)
