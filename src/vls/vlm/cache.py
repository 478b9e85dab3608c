"""A content-addressed on-disk cache of requests and responses, and replay from it.

Layout of a cache folder DIR:
  DIR/<backend id>/backend.json       {"backend": "openai:gpt-4o"}   (id = sha256(name)[:16])
  DIR/<backend id>/<key>.json         {"key", "backend", "request": {...}, "response": text}
  DIR/<backend id>/<key>.error.json   {"key", "backend", "request": {...}, "error": message}
key = sha256 of the canonical JSON of (backend name, system text, user text, sha256 of the
image bytes, max_tokens). Files are written whole (temporary file + rename), so parallel
episode processes can share a folder.

`CachedBackend` answers a recorded request without calling the model; a recorded *failure*
(every retry failed) is tried live again. `ReplayBackend` (`--vlm replay:DIR`) never calls a
model: it serves recorded responses, re-raises recorded failures as `VLMUnavailable` (so the
same fallback happens), and raises `ReplayMissError` on a request that was never recorded.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

from vls.vlm.base import VLMBackend, VLMConfigError, VLMError, VLMRequest, VLMUnavailable


class ReplayMissError(VLMError):
    """`replay:DIR` was asked something that was never recorded there."""


def canonical_request(backend: str, request: VLMRequest) -> dict:
    return {"backend": backend, "system": request.system, "user": request.user,
            "image_sha256": request.image_sha256(), "max_tokens": request.max_tokens}


def request_key(backend: str, request: VLMRequest) -> str:
    text = json.dumps(canonical_request(backend, request), sort_keys=True, ensure_ascii=True,
                      separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _backend_dir(root: Path, backend: str) -> Path:
    return root / hashlib.sha256(backend.encode("utf-8")).hexdigest()[:16]


def _write_json(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=".json")
    with os.fdopen(fd, "w") as f:
        json.dump(data, f, indent=1)
    os.replace(tmp, path)


def _read_json(path: Path) -> dict | None:
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return data if isinstance(data, dict) else None


class CachedBackend:
    """Serve recorded answers; record new ones (and failures, for replay)."""

    def __init__(self, inner: VLMBackend, directory: str | Path) -> None:
        self.inner, self.root = inner, Path(directory)
        self.name = inner.name
        self.hits = self.misses = 0
        self._dir = _backend_dir(self.root, self.name)

    def complete(self, request: VLMRequest) -> str:
        key = request_key(self.name, request)
        entry = _read_json(self._dir / f"{key}.json")
        if entry is not None and isinstance(entry.get("response"), str):
            self.hits += 1
            return entry["response"]
        self.misses += 1
        if not (self._dir / "backend.json").exists():
            _write_json(self._dir / "backend.json", {"backend": self.name})
        record = {"key": key, "backend": self.name,
                  "request": canonical_request(self.name, request) | {"purpose": request.purpose}}
        try:
            text = self.inner.complete(request)
        except VLMUnavailable as e:
            _write_json(self._dir / f"{key}.error.json", record | {"error": str(e)})
            raise
        _write_json(self._dir / f"{key}.json", record | {"response": text})
        (self._dir / f"{key}.error.json").unlink(missing_ok=True)
        return text


class ReplayBackend:
    """Answers only from a cache folder; never sends a request."""

    def __init__(self, directory: str | Path) -> None:
        self.root = Path(directory)
        if not self.root.is_dir():
            raise VLMConfigError(f"replay:{directory}: no such folder (give the vlm-cache "
                                 "folder of an earlier run)")
        self.backends = sorted(
            d["backend"] for p in self.root.glob("*/backend.json")
            if (d := _read_json(p)) is not None and isinstance(d.get("backend"), str))
        if not self.backends:
            raise VLMConfigError(f"replay:{directory}: no recorded responses in this folder")
        self.name = self.backends[0] if len(self.backends) == 1 else f"replay:{directory}"
        self.served = 0

    def complete(self, request: VLMRequest) -> str:
        for backend in self.backends:
            folder = _backend_dir(self.root, backend)
            key = request_key(backend, request)
            entry = _read_json(folder / f"{key}.json")
            if entry is not None and isinstance(entry.get("response"), str):
                self.served += 1
                return entry["response"]
            failed = _read_json(folder / f"{key}.error.json")
            if failed is not None:
                self.served += 1
                raise VLMUnavailable(str(failed.get("error", "recorded failure")))
        raise ReplayMissError(
            f"replay:{self.root}: this request was never recorded ({request.purpose or 'request'}"
            f", key {request_key(self.backends[0], request)[:12]}..., user text starts "
            f"{request.user[:80]!r}); rerun with the live backend and --cache to record it")
