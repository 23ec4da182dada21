"""Signed envelopes (protocol v1): HMAC-SHA256, timestamp, nonce, replay cache, key files.

An envelope is a JSON object::

    {"v": 1, "kind": "goal.submit", "robot": "ugv1", "ts": 1718000000.25,
     "nonce": "9f2c...", "body": {...}, "sig": "<64 hex>"}

``sig`` is HMAC-SHA256 (per-robot key) over :func:`canonical` of every other member: sorted keys,
no whitespace, UTF-8, no NaN/Infinity. ``ts`` is the sender's UNIX time [s]; the robot accepts
``|now - ts| <= max_skew_s`` and each nonce once within that window.

A key file holds 32 random bytes as hex (``#`` lines are comments); it must not be readable by
group or others (``chmod 600``), or :func:`load_key` refuses it.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
import secrets
import stat
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ugv_stack.errors import UserError
from ugv_stack.goals import reasons as R
from ugv_stack.goals.reasons import Reject

ENVELOPE_VERSION = 1
KIND_SUBMIT = "goal.submit"
KIND_CANCEL = "goal.cancel"
KEY_BYTES = 32
DEFAULT_MAX_SKEW_S = 30.0  # accepted |robot clock - sender clock| [s]
REPLAY_CACHE_MAX = 100_000  # nonces remembered at most (oldest evicted first)
_NONCE_RE = re.compile(r"^[A-Za-z0-9_-]{16,64}$")
_SIG_RE = re.compile(r"^[0-9a-f]{64}$")


def canonical(obj: Any) -> bytes:
    """The signed byte form: sorted-key compact JSON, UTF-8, NaN/Infinity refused."""
    return json.dumps(
        obj, sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
    ).encode("utf-8")


def content_hash(obj: Any) -> str:
    """SHA-256 hex of :func:`canonical` (the goal queue's "same content" test)."""
    return hashlib.sha256(canonical(obj)).hexdigest()


# -- key files ------------------------------------------------------------------------------
def default_key_path(robot: str) -> Path:
    """``$UGV_STACK_KEY_DIR/<robot>.key``, by default under ``~/.config/ugv-stack/keys``."""
    base = os.environ.get("UGV_STACK_KEY_DIR", "~/.config/ugv-stack/keys")
    return Path(base).expanduser() / f"{robot}.key"


def keygen(
    path: str | Path, *, force: bool = False, rng: Callable[[int], bytes] = os.urandom
) -> Path:
    """Write a new random key to ``path`` with mode 0600 (parent made 0700 if missing)."""
    path = Path(path)
    if path.is_dir():
        raise UserError(f"{path}: is a folder; give the key file's path")
    if path.exists() and not force:
        raise UserError(f"{path}: key file already exists (pass --force to replace it)")
    path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
    key = rng(KEY_BYTES)
    text = f"# ugv-stack link key (HMAC-SHA256, {KEY_BYTES} bytes hex); keep secret\n{key.hex()}\n"
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode())
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    return path


def load_key(path: str | Path) -> bytes:
    """Read a key file; refuse one that is missing, malformed or readable by group/others."""
    path = Path(path).expanduser()
    try:
        st = path.stat()
    except FileNotFoundError:
        raise UserError(
            f"{path}: key file not found (create one with `ugv-stack ground keygen --out {path}`)"
        ) from None
    if not stat.S_ISREG(st.st_mode):
        raise UserError(f"{path}: key file is not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise UserError(
            f"{path}: key file is readable by group/others (mode {mode:04o}); run `chmod 600 {path}`"
        )
    lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith("#")]
    try:
        if len(lines) != 1:
            raise ValueError
        key = bytes.fromhex(lines[0])
    except ValueError:
        raise UserError(
            f"{path}: key file must hold one line of hex (see `ground keygen`)"
        ) from None
    if len(key) < KEY_BYTES:
        raise UserError(f"{path}: key is {len(key)} bytes; at least {KEY_BYTES} are required")
    return key


# -- sign / verify --------------------------------------------------------------------------
def _mac(key: bytes, unsigned: dict) -> str:
    return hmac.new(key, canonical(unsigned), hashlib.sha256).hexdigest()


class Signer:
    """Ground side: wraps a body into a signed envelope for ``robot``."""

    def __init__(self, key: bytes, robot: str, nonce: Callable[[], str] | None = None) -> None:
        self._key = key
        self.robot = robot
        self._nonce = nonce or (lambda: secrets.token_hex(16))

    def envelope(self, kind: str, body: dict, now: float) -> dict:
        env = {
            "v": ENVELOPE_VERSION,
            "kind": kind,
            "robot": self.robot,
            "ts": float(now),
            "nonce": self._nonce(),
            "body": body,
        }
        env["sig"] = _mac(self._key, env)
        return env

    def sign(self, kind: str, body: dict, now: float) -> bytes:
        """The envelope as wire bytes (canonical JSON)."""
        return canonical(self.envelope(kind, body, now))


class Verifier:
    """Robot side: checks signature, robot, kind, clock skew and nonce reuse.

    ``verify`` raises :class:`Reject` with ``unsigned``, ``unknown_schema``, ``missing_field``,
    ``wrong_type``, ``bad_signature``, ``wrong_robot``, ``wrong_kind``, ``stale`` or ``replayed``.
    A nonce is remembered only once the rest checks out, so forgeries cannot fill the cache.
    """

    def __init__(
        self,
        key: bytes,
        robot: str,
        max_skew_s: float = DEFAULT_MAX_SKEW_S,
        cache_max: int = REPLAY_CACHE_MAX,
    ) -> None:
        self._key = key
        self.robot = robot
        self.max_skew_s = float(max_skew_s)
        self._cache_max = int(cache_max)
        self._seen: OrderedDict[str, tuple[float, float]] = OrderedDict()  # nonce -> (now, ts)
        self._ts_floor = -math.inf  # ts at or below this is stale (evicted nonces)
        self._lock = threading.Lock()

    def verify(self, env: Any, kind: str, now: float) -> dict:
        """Return the envelope's ``body`` if ``env`` is a valid, fresh ``kind`` message."""
        if not isinstance(env, dict):
            raise Reject(R.WRONG_TYPE, "expected a signed envelope (a JSON object)")
        if "sig" not in env:
            raise Reject(R.UNSIGNED, "no 'sig' member")
        if env.get("v") != ENVELOPE_VERSION or isinstance(env.get("v"), bool):
            raise Reject(R.UNKNOWN_SCHEMA, f"envelope v={env.get('v')!r}; this robot speaks v=1")
        for name, types in (
            ("kind", str),
            ("robot", str),
            ("ts", (int, float)),
            ("nonce", str),
            ("body", dict),
            ("sig", str),
        ):
            if name not in env:
                raise Reject(R.MISSING_FIELD, f"envelope.{name}")
            v = env[name]
            if isinstance(v, bool) or not isinstance(v, types):
                raise Reject(R.WRONG_TYPE, f"envelope.{name}: got {type(v).__name__}")
        if not _NONCE_RE.match(env["nonce"]):
            raise Reject(R.BAD_VALUE, "envelope.nonce: expected 16-64 characters [A-Za-z0-9_-]")
        unsigned = {k: v for k, v in env.items() if k != "sig"}
        try:
            expected = _mac(self._key, unsigned)
        except ValueError:  # NaN / Infinity cannot be canonical
            raise Reject(R.BAD_VALUE, "envelope holds NaN or Infinity") from None
        if not (_SIG_RE.match(env["sig"]) and hmac.compare_digest(expected, env["sig"])):
            raise Reject(R.BAD_SIGNATURE, "HMAC-SHA256 does not match this robot's key")
        if env["robot"] != self.robot:
            raise Reject(R.WRONG_ROBOT, f"signed for {env['robot']!r}, this is {self.robot!r}")
        if env["kind"] != kind:
            raise Reject(R.WRONG_KIND, f"got {env['kind']!r} where {kind!r} was expected")
        ts = float(env["ts"])
        if not abs(now - ts) <= self.max_skew_s:
            raise Reject(
                R.STALE, f"timestamp is {now - ts:+.1f} s off (limit {self.max_skew_s:.0f} s)"
            )
        with self._lock:
            self._prune(now)
            if ts <= self._ts_floor:
                raise Reject(R.STALE, "timestamp older than the replay cache")
            if env["nonce"] in self._seen:
                raise Reject(R.REPLAYED, f"nonce {env['nonce']} already used")
            self._seen[env["nonce"]] = (now, ts)
            while len(self._seen) > self._cache_max:
                _, (_, old_ts) = self._seen.popitem(last=False)
                self._ts_floor = max(self._ts_floor, old_ts)
        return env["body"]

    def _prune(self, now: float) -> None:
        # A replay of a nonce first seen at t0 passes the skew test only before t0 + 2 * skew.
        horizon = now - 2.0 * self.max_skew_s
        while self._seen:
            nonce, (seen_at, _) = next(iter(self._seen.items()))
            if seen_at >= horizon:
                break
            del self._seen[nonce]

    def __len__(self) -> int:
        return len(self._seen)
