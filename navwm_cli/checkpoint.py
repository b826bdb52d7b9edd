"""Checkpoints: safetensors weights, the config that built them, and training state.

A checkpoint is a directory ``<run>/checkpoints/step_<N>/`` holding

```
model.safetensors   the online weights
ema.safetensors     the EMA weights (what generation and planning use)
config.json         the full navwm config, the model config and the codec config
state.pt            optimiser, scheduler, step, RNG states (for resuming)
```

It is written to a temporary directory and renamed into place, so a kill at
any moment leaves either the old set of checkpoints or the new one. ``latest``
names the newest complete checkpoint; only the newest ``keep_last`` are kept.
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from navwm_cli.errors import NavwmError

CKPT_DIR = "checkpoints"
#: What a checkpoint directory holds its network in: weights, or an exported graph (``world/graph.py``).
WEIGHT_FILES = ("model.safetensors", "model.onnx", "model.torchscript.pt")
TMP_PREFIX = ".tmp-"


class CheckpointError(NavwmError):
    """A checkpoint is missing, incomplete, or does not fit the model asked for."""


class DamagedCheckpoint(CheckpointError):
    """A checkpoint file cannot be read: truncated or corrupted on disk."""


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def load_weights_into(module: torch.nn.Module, weights: dict[str, torch.Tensor], source: Path | str) -> None:
    """``module.load_state_dict(weights)``, with a mismatch reported as one line naming ``source``."""
    try:
        module.load_state_dict(weights)
    except RuntimeError as e:
        raise CheckpointError(f"{source}: its weights do not fit this model ({_first_line(e).rstrip(':.')}); "
                              "it was made with another --model or other model settings") from None


@dataclass
class Checkpoint:
    path: Path
    config: dict[str, Any]  # config.json
    step: int

    def weights(self, ema: bool = True) -> dict[str, torch.Tensor]:
        if self.config.get("graph"):
            raise CheckpointError(f"{self.path}: holds an exported {self.config['graph'].get('format')} graph, not "
                                  "weights: plan, generate and evaluate run it; training and export need the "
                                  "checkpoint it was exported from")
        name = "ema.safetensors" if ema and (self.path / "ema.safetensors").exists() else "model.safetensors"
        path = self.path / name
        try:
            return load_file(path)
        except Exception as e:  # safetensors raises its own SafetensorError, and OSError
            raise DamagedCheckpoint(f"{path}: cannot be read ({_first_line(e)}); the file is damaged or truncated") from None

    def state(self) -> dict[str, Any]:
        """The resume state, read with torch's restricted unpickler: tensors and plain containers
        only, so a shared run directory cannot run code through a crafted ``state.pt``."""
        path = self.path / "state.pt"
        try:
            return torch.load(path, map_location="cpu", weights_only=True)
        except (EOFError, RuntimeError, OSError) as e:
            raise DamagedCheckpoint(f"{path}: cannot be read ({_first_line(e)}); the file is damaged or truncated") from None
        except pickle.UnpicklingError as e:
            raise CheckpointError(f"{path}: refused to load: it holds more than tensors and plain values "
                                  f"(a resume state never does; {_first_line(e)})") from None


def _state_dict(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    module = getattr(module, "module", module)  # unwrap DDP
    return {k: v.detach().cpu().contiguous() for k, v in module.state_dict().items()}


def save_checkpoint(
    run_dir: str | Path,
    step: int,
    model: torch.nn.Module,
    ema: torch.nn.Module | None,
    config: dict[str, Any],
    state: dict[str, Any],
    keep_last: int = 3,
) -> Path:
    """Write checkpoint ``step`` atomically, point ``latest`` at it, prune old ones."""
    root = Path(run_dir) / CKPT_DIR
    root.mkdir(parents=True, exist_ok=True)
    name = f"step_{step:08d}"
    tmp = root / f"{TMP_PREFIX}{name}.{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        tmp.mkdir()
        save_file(_state_dict(model), tmp / "model.safetensors")
        if ema is not None:
            save_file(_state_dict(ema), tmp / "ema.safetensors")
        (tmp / "config.json").write_text(json.dumps({**config, "step": step}, indent=1, default=str))
        torch.save({**state, "step": step}, tmp / "state.pt")
    except Exception as e:  # a full disk or a read-only mount: OSError, or RuntimeError from torch.save
        shutil.rmtree(tmp, ignore_errors=True)
        raise CheckpointError(f"{root}: could not write the checkpoint of step {step} ({_first_line(e)}); is the "
                              "disk full or read-only? Earlier checkpoints are intact") from None
    final = root / name
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
    latest_tmp = root / f"{TMP_PREFIX}latest.{os.getpid()}"
    latest_tmp.write_text(name + "\n")
    os.replace(latest_tmp, root / "latest")
    steps = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("step_"))
    for old in steps[:-keep_last] if keep_last > 0 else []:
        shutil.rmtree(old)
    return final


ASSETS = Path(__file__).resolve().parent / "assets"
#: What ``shipped`` names: the world model ``navwm plan``, ``serve``, ``evaluate`` and ``demo`` use when given
#: ``shipped``. Since 2026-12-24 the distilled student (docs/results.md, "Speed": a 32 x 3 plan step at
#: 0.35x / 0.40x of its teacher's, level with it on 216 validation image episodes with the map clearance);
#: its teacher, the default before, is ``shipped:unet3d-cpu-apartments``.
SHIPPED_DEFAULT = "unet3d-cpu-distilled-apartments"
#: The shipped RGB-only world model (48 x 64, 4:3, no depth): what ``shipped`` means on data without depth.
SHIPPED_RGB = "unet3d-cpu-rgb-apartments"


def shipped(name: str = SHIPPED_DEFAULT) -> Path:
    """The directory of a checkpoint that ships with navwm (``navwm_cli/assets/<name>``)."""
    path = ASSETS / name
    if not (path / "config.json").exists():
        known = sorted(p.name for p in ASSETS.iterdir() if (p / "config.json").exists()) if ASSETS.is_dir() else []
        raise CheckpointError(f"no shipped checkpoint {name!r}; navwm ships {known or 'none'}")
    return path


def named_shipped(spec: str) -> str:
    """``shipped`` as the model it names today (``shipped:NAME``); every other spec as given."""
    return f"shipped:{SHIPPED_DEFAULT}" if str(spec) == "shipped" else str(spec)


def find_checkpoint(path: str | Path) -> Path | None:
    """A checkpoint directory from itself, a file in it (config.json, the weights or graph), a run
    directory, its checkpoints/ folder, or ``shipped[:NAME]``."""
    text = str(path)
    if text == "shipped" or text.startswith("shipped:"):
        return shipped(text.partition(":")[2] or SHIPPED_DEFAULT)
    p = Path(path)
    if p.is_file() and p.name in ("config.json", *WEIGHT_FILES, "ema.safetensors"):
        p = p.parent
    if (p / "config.json").exists() and any((p / name).exists() for name in WEIGHT_FILES):
        return p
    for root in (p / CKPT_DIR, p):
        found = _newest_first(root)
        if found:
            return found[0]
    return None


def _newest_first(root: Path) -> list[Path]:
    """The complete checkpoints in a checkpoints/ folder, newest first (``latest`` first where it names one)."""
    if not root.is_dir():
        return []
    steps = sorted((q for q in root.glob("step_*") if (q / "config.json").exists()), reverse=True)
    latest = root / "latest"
    named = root / latest.read_text().strip() if latest.exists() else None
    return [named, *(q for q in steps if q != named)] if named in steps else steps


def resumable_checkpoints(run_dir: str | Path) -> list[Path]:
    """A run directory's complete checkpoints, newest first (``latest`` first where it names one)."""
    return _newest_first(Path(run_dir) / CKPT_DIR)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Load the checkpoint at ``path`` (a checkpoint, run or checkpoints directory)."""
    found = find_checkpoint(path)
    if found is None:
        raise CheckpointError(f"{path}: no checkpoint there (expected config.json + model.safetensors, or a run directory)")
    try:
        config = json.loads((found / "config.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DamagedCheckpoint(f"{found / 'config.json'}: cannot be read ({_first_line(e)}); "
                                "the file is damaged or truncated") from None
    return Checkpoint(found, config, int(config.get("step", 0)))


def load_trained(path: str | Path, arch: str, command: str, build: Any) -> tuple[torch.nn.Module, Checkpoint]:
    """The EMA model of a checkpoint whose ``model.arch`` is ``arch`` (written by ``command``), built by
    ``build(config["model"])``; any other checkpoint is refused with a message naming both."""
    ck = load_checkpoint(path)
    found = ck.config.get("model", {}).get("arch")
    if found != arch:
        raise CheckpointError(f"{ck.path}: not a {command} checkpoint (its model is {found!r}; `navwm {command}` "
                              f"writes {arch!r})")
    model = build(ck.config["model"])
    load_weights_into(model, ck.weights(ema=True), ck.path)
    return model, ck


def clean_partial(run_dir: str | Path) -> None:
    root = Path(run_dir) / CKPT_DIR
    if root.is_dir():
        for p in root.iterdir():
            if p.name.startswith(TMP_PREFIX):
                shutil.rmtree(p) if p.is_dir() else p.unlink()


EXPORT_FILES = ("model.safetensors", "config.json", "MODEL_CARD.md")


def model_card(ck: Checkpoint, weights: dict[str, torch.Tensor], half: bool, source: str | None = None) -> str:
    """MODEL_CARD.md of an export: what the model is, what it was trained on and how, and the last
    held-out figures its run logged (the ``probe_*`` and action-gain fields of ``metrics.jsonl``)."""
    cfg, model = ck.config.get("navwm", {}), ck.config.get("model", {})
    train, arch = cfg.get("train", {}), model.get("arch", "?")
    params = sum(v.numel() for v in weights.values())
    name = (cfg.get("policy" if arch == "gnm" else "critic" if arch == "critic" else "model", {}).get("name")
            or arch)
    datasets = (ck.config.get("datasets") or ck.config.get("policy", {}).get("datasets")
                or ck.config.get("critic", {}).get("datasets") or ["(not recorded)"])
    lines = [f"# {name} ({arch})", "",
             f"- parameters: {params:,}; weights: EMA, {'float16' if half else 'float32'}",
             f"- trained: step {ck.step} of {train.get('steps', '?')}, batch {train.get('batch_size', '?')}, "
             f"lr {train.get('lr', '?')}, seed {train.get('seed', '?')}",
             f"- frames: {cfg.get('robot', {}).get('image_size', '?')} px",
             "- data: " + ", ".join(dataset_label(d) for d in datasets)]
    if arch == "gnm":
        p = cfg.get("policy", {})
        lines.append(f"- goal network: waypoint step {p.get('waypoint_spacing')} frames, distances up to "
                     f"{p.get('max_distance')} steps, ViNT sampling and loss (alpha {p.get('alpha')})")
    elif arch == "critic":
        c = ck.config.get("critic", {})
        lines.append(f"- goal-progress critic: {c.get('states', '?')} start states, candidates imagined by "
                     f"{', '.join(c.get('imaginers', [])) or '?'}; text goals through {c.get('text_encoder', '?')}")
    else:
        o, m = cfg.get("objective", {}), cfg.get("model", {})
        lines.append(f"- world model: codec {ck.config.get('codec', {}).get('codec', m.get('codec'))}, objective "
                     f"{o.get('name')} (d_min {o.get('d_min')}, {o.get('parameterization')} parameterisation), "
                     f"sampling {cfg.get('data', {}).get('sampling')}, geometric prior {m.get('geometric_prior')}")
    lines.append(f"- exported from: {source or source_label(ck.path, ck.path)}")
    metrics = ck.path.parent.parent / "metrics.jsonl"
    probes = []
    if metrics.is_file():
        for line in metrics.read_text(errors="replace").splitlines():
            try:
                row = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(row, dict) and row.get("step", 0) <= ck.step and any(k.startswith(("probe_", "action_gain"))
                                                                              for k in row):
                probes.append(row)
    if probes:
        last = probes[-1]
        figures = ", ".join(f"{k} {v:.3f}" for k, v in last.items()
                            if k.startswith(("probe_", "action_gain")) and isinstance(v, int | float))
        lines += ["", f"Last held-out probe of its run (step {last['step']}, `metrics.jsonl`): {figures}."]
    elif (ck.path / "MODEL_CARD.md").is_file() and "Last held-out probe" in (ck.path / "MODEL_CARD.md").read_text():
        # An export of an export (e.g. of a shipped asset): the figures its own card recorded.
        card = (ck.path / "MODEL_CARD.md").read_text()
        lines += ["", card[card.index("Last held-out probe"):].split("\n\n")[0].strip()]
    else:
        lines += ["", "No held-out probe was logged by its run (no `metrics.jsonl` beside its checkpoints)."]
    return "\n".join(lines) + "\n"


def source_label(given: str | Path, found: Path) -> str:
    """How an export names the checkpoint it came from (``exported_from``, the model card): in the
    form the user gave, never an absolute path of this machine. ``shipped[:NAME]`` (or a path into
    navwm's assets) is ``shipped:NAME``; a relative path stays relative; an absolute one becomes
    relative to the working directory when it lies below it, else ``RUN/checkpoints/step_N`` (or
    the directory's own name)."""
    text = str(given)
    if text == "shipped" or text.startswith("shipped:") or found.resolve().parent == ASSETS:
        return f"shipped:{found.name}"
    if not found.is_absolute():
        return found.as_posix()
    try:
        return found.relative_to(Path.cwd()).as_posix()
    except ValueError:
        pass
    if found.parent.name == CKPT_DIR:
        return f"{found.parent.parent.name}/{CKPT_DIR}/{found.name}"
    return found.name


def dataset_label(given: str | Path) -> str:
    """How an export names a training dataset: relative to the working directory when it lies below
    it, else its own name, so that no absolute path of the training machine ships."""
    path = Path(given)
    if not path.is_absolute():
        return path.as_posix()
    try:
        return path.relative_to(Path.cwd()).as_posix()
    except ValueError:
        return path.name


def prepare_export_dir(out: str | Path, force: bool, names: tuple[str, ...]) -> Path:
    """``out``, created; a non-empty one only with ``force`` (then only ``names`` will be replaced there)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CheckpointError(f"--out {out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise CheckpointError(f"--out {out}: not empty; --force replaces only navwm's own files there "
                              f"({', '.join(names)}) and keeps everything else")
    out.mkdir(parents=True, exist_ok=True)
    return out


def export_checkpoint(path: str | Path, out: str | Path, half: bool = True, force: bool = False) -> Path:
    """A slim inference checkpoint: the EMA weights (fp16 when ``half``), config.json and a model card, no state.

    The result loads like any checkpoint (``model.safetensors`` holds the EMA weights). A
    non-empty ``out`` is refused unless ``force``; even then only :data:`EXPORT_FILES` are
    replaced (each written aside, then renamed into place) and everything else there is kept,
    so exporting into a folder with a README and logs beside the weights loses nothing.
    """
    ck = load_checkpoint(path)
    weights = ck.weights(ema=True)
    if half:
        weights = {k: v.half() if v.is_floating_point() else v for k, v in weights.items()}
    out = prepare_export_dir(out, force, EXPORT_FILES)
    source = source_label(path, ck.path)
    config = {**ck.config, "exported_from": source, "dtype": "float16" if half else "float32"}
    for holder in (config, config.get("policy"), config.get("critic")):
        if isinstance(holder, dict) and isinstance(holder.get("datasets"), list):
            holder["datasets"] = [dataset_label(d) for d in holder["datasets"]]
    tmp = {name: out / f"{TMP_PREFIX}{name}.{os.getpid()}" for name in EXPORT_FILES}
    save_file(weights, tmp["model.safetensors"])
    tmp["config.json"].write_text(json.dumps(config, indent=1, default=str))
    tmp["MODEL_CARD.md"].write_text(model_card(ck, weights, half, source))
    for name in EXPORT_FILES:
        os.replace(tmp[name], out / name)
    return out
