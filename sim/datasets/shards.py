"""Shards of a data set: the unit of work that is made, committed and checked on its own (issue 16).

A data set is a list of items (scenes) split into shards of consecutive items. A worker makes
every item folder of its shard (each folder appears atomically), then writes the shard's record
``shards/<shard:05d>.json`` atomically: the items and the SHA-256 of every file they hold. The
record is written last, so a shard is complete exactly when its record exists and every file
still matches it. A resumed run keeps the intact shards and makes the others again from scratch,
their item folders removed first (an interrupted shard may have some of its folders, a corrupted
one a file that differs): every item is a function of the data set's arguments alone, so the
result is byte for byte what an uninterrupted run makes.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

from mvrope.errors import InputFileError
from mvrope.io.atomic import write_text_atomic

RECORD_DIR = "shards"
RECORD_SCHEMA = "mvrope-shard/1"
_HASH_CHUNK = 1 << 20


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of a data set: the item (scene) numbers it makes, in order."""

    index: int
    items: tuple[int, ...]


def plan_shards(n_items: int, shard_size: int) -> list[Shard]:
    """Items 0..n-1 in shards of ``shard_size`` consecutive items (the last one may be shorter)."""
    if shard_size < 1:
        raise ValueError(f"shard size must be >= 1, got {shard_size}")
    return [Shard(k, tuple(range(start, min(start + shard_size, n_items))))
            for k, start in enumerate(range(0, n_items, shard_size))]


def record_path(root: Path, shard: Shard) -> Path:
    return Path(root) / RECORD_DIR / f"{shard.index:05d}.json"


def file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_HASH_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


def folder_files(root: Path, folders: list[str]) -> list[str]:
    """Every file under ``folders`` (paths relative to ``root``; a path that is a file is itself),
    as sorted relative POSIX paths."""
    root = Path(root)
    out = []
    for folder in folders:
        path = root / folder
        if path.is_file():
            out.append(Path(folder).as_posix())
        else:
            out += [p.relative_to(root).as_posix() for p in path.rglob("*") if p.is_file()]
    return sorted(out)


def write_record(root: Path, shard: Shard, folders: list[str], extra: dict | None = None) -> dict:
    """Checksum every file of the shard's item ``folders`` and write its record (atomically, last)."""
    root = Path(root)
    files = {rel: file_sha256(root / rel) for rel in folder_files(root, folders)}
    record = {"schema": RECORD_SCHEMA, "shard": shard.index, "items": list(shard.items), "folders": list(folders),
              "files": files, **(extra or {})}
    write_text_atomic(record_path(root, shard), json.dumps(record, indent=1, sort_keys=True) + "\n")
    return record


def read_record(root: Path, shard: Shard) -> dict | None:
    """The shard's record, or None when there is none or it is unreadable or not this shard's."""
    path = record_path(root, shard)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("schema") != RECORD_SCHEMA or record.get("shard") != shard.index \
            or record.get("items") != list(shard.items) or not isinstance(record.get("files"), dict):
        return None
    return record


def shard_problem(root: Path, shard: Shard) -> str | None:
    """None when the shard is complete and intact, else what is wrong (for the log): no record, a
    file missing, changed or not in the record."""
    root = Path(root)
    record = read_record(root, shard)
    if record is None:
        return "no record"
    present = folder_files(root, record.get("folders", []))
    if present != sorted(record["files"]):
        missing = sorted(set(record["files"]) - set(present))
        return f"missing {missing[0]}" if missing else f"unexpected {sorted(set(present) - set(record['files']))[0]}"
    for rel, sha in record["files"].items():
        if file_sha256(root / rel) != sha:
            return f"changed {rel}"
    return None


def clear_shard(root: Path, shard: Shard, folders: list[str]) -> None:
    """Remove a shard's record and item folders or files (and their temporary siblings) before it is
    made again."""
    root = Path(root)
    record = record_path(root, shard)
    record.unlink(missing_ok=True)
    for stale in record.parent.glob(f".{record.name}.*.partial") if record.parent.is_dir() else ():
        stale.unlink(missing_ok=True)  # a record write that was cut short
    for folder in folders:
        target = root / folder
        if target.is_file():
            target.unlink()
        shutil.rmtree(target, ignore_errors=True)
        for stale in target.parent.glob(f".{target.name}.*.partial") if target.parent.is_dir() else ():
            shutil.rmtree(stale, ignore_errors=True)


def prepare_manifest(out_dir: Path, wanted: dict, text: str | None = None, legacy_keys: tuple[str, ...] = ()) -> bool:
    """Write the data set's manifest (``text``, default ``wanted`` as sorted JSON), or check that the
    one there is the same: a resumed run. True when the one there lacks ``legacy_keys`` (a data set
    made by an older version) and equals ``wanted`` without them; other arguments are an error."""
    path = Path(out_dir) / "manifest.json"
    text = text if text is not None else json.dumps(wanted, indent=1, sort_keys=True) + "\n"
    if path.is_file():
        try:
            existing = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise InputFileError(path, f"not a readable JSON manifest: {exc}") from None
        wanted = json.loads(text)
        legacy = isinstance(existing, dict) and bool(legacy_keys) and not any(k in existing for k in legacy_keys)
        if legacy:
            for key in legacy_keys:
                wanted.pop(key, None)
        if existing != wanted:
            raise InputFileError(path, "the folder holds a data set made with other arguments; "
                                       "use a new --out or the same arguments to resume")
        return legacy
    if Path(out_dir).is_dir() and any(Path(out_dir).iterdir()):
        raise InputFileError(out_dir, "folder exists, is not empty and has no manifest.json")
    write_text_atomic(path, text)
    return False
