"""Authenticated plans: the planner signs each Plan (Ed25519), the executors verify it.

The Fast DDS wheel has no DDS Security, so any process on the domain could publish on
``/dsip/plan``; the signature is therefore carried in the application message itself, in the Plan's
``signature`` field (``msgs/dsip_msgs/msg/Plan.msg``).

What is signed: ``SIGNING_CONTEXT`` + the plan id (uint64, little endian) + the header stamp in
nanoseconds (int64, little endian) + the Plan's CDR bytes with an EMPTY signature field. The id and
the stamp are inside those bytes already; they are put in front as well so that what a signature
vouches for can be read without parsing the message. The signature field sits right after
``step``, before the trajectories: it is found by reading the header only, and a 64-byte signature
(a multiple of 8) leaves the CDR alignment of everything after it unchanged, so removing it gives
exactly the bytes of the same message encoded unsigned.

What an executor rejects (``PlanVerifier.check``, each counted by reason):
- ``unsigned``: an empty signature field;
- ``forged``: a signature that is not 64 bytes or does not verify with the planner's public key
  (a changed byte anywhere in the plan, or a key other than the planner's);
- ``stale``: a plan whose stamp is more than ``max_age_s`` older than the executor's current
  simulation time;
- ``replayed``: a plan whose stamp is not newer than that of the newest plan already accepted (a
  recorded plan sent again, a duplicate delivery, or a plan overtaken by a newer one);
- ``malformed``: bytes whose header cannot be read.

Keys: ``generate_key_pair(DIR)`` (``dsip keys DIR``) writes ``plan_signing_key.pem`` (PKCS#8,
mode 0600, for the planner) and ``plan_verify_key.pem`` (SubjectPublicKeyInfo, for the executors),
and refuses to overwrite either. No ROS imports.
"""

from __future__ import annotations

import math
import os
import struct
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

SIGNING_CONTEXT = b"dsip-plan-v1\x00"
SIGNATURE_BYTES = 64
PRIVATE_KEY_FILE = "plan_signing_key.pem"
PUBLIC_KEY_FILE = "plan_verify_key.pem"

REASON_UNSIGNED = "unsigned"
REASON_FORGED = "forged"
REASON_STALE = "stale"
REASON_REPLAYED = "replayed"
REASON_MALFORMED = "malformed"
REJECTION_REASONS = (REASON_UNSIGNED, REASON_FORGED, REASON_STALE, REASON_REPLAYED, REASON_MALFORMED)

_NS = 1_000_000_000


class SigningError(ValueError):
    """A key or a plan that cannot be used for signing or verifying."""


class KeyFileError(SigningError):
    """A key file that is missing, unreadable, of the wrong kind, or that would be overwritten."""


class PlanBytesError(SigningError):
    """Plan bytes whose header or signature field cannot be read."""


@dataclass(frozen=True)
class SignatureSlot:
    """Where a serialized Plan keeps its signature, and what it vouches for."""

    plan_id: int
    step: int
    stamp_ns: int
    length_offset: int      # byte offset of the signature field's uint32 length
    signature: bytes

    @property
    def end_offset(self) -> int:
        return self.length_offset + 4 + len(self.signature)


def signature_slot(data: bytes) -> SignatureSlot:
    """Read a Plan's header, id, step and signature field (XCDR1, either byte order)."""
    if len(data) < 16 or data[0] != 0 or data[1] not in (0, 1):
        raise PlanBytesError("not a CDR-encapsulated message")
    e = "<" if data[1] == 1 else ">"
    try:
        sec, nanosec, str_len = struct.unpack_from(e + "iII", data, 4)
        off = 16 + str_len                        # after header.frame_id
        off += (-(off - 4)) % 8
        plan_id, step = struct.unpack_from(e + "QQ", data, off)
        off += 16                                 # 8-aligned, so the uint32 length needs no padding
        (n_sig,) = struct.unpack_from(e + "I", data, off)
    except struct.error as exc:
        raise PlanBytesError(f"plan of {len(data)} bytes is truncated before its signature") from exc
    if off + 4 + n_sig > len(data):
        raise PlanBytesError(f"signature of {n_sig} bytes does not fit in a plan of {len(data)} bytes")
    return SignatureSlot(plan_id=int(plan_id), step=int(step), stamp_ns=sec * _NS + nanosec,
                         length_offset=off, signature=bytes(data[off + 4:off + 4 + n_sig]))


def _unsigned_bytes(data: bytes, slot: SignatureSlot) -> bytes:
    """The same message with an empty signature field (valid CDR for a 64-byte or empty one)."""
    length = struct.pack("<I" if data[1] == 1 else ">I", 0)
    return data[:slot.length_offset] + length + data[slot.end_offset:]


def _signed_message(slot: SignatureSlot, unsigned: bytes) -> bytes:
    return SIGNING_CONTEXT + struct.pack("<Qq", slot.plan_id, slot.stamp_ns) + unsigned


# --- keys ------------------------------------------------------------------------------------


def generate_key_pair(out_dir: Path) -> tuple[Path, Path]:
    """Write a new key pair into ``out_dir`` (created if missing); returns (private, public) paths.

    The private key file is created with mode 0600 (O_EXCL: an existing file is never replaced);
    KeyFileError when either file exists already."""
    out_dir = Path(out_dir)
    private_path, public_path = out_dir / PRIVATE_KEY_FILE, out_dir / PUBLIC_KEY_FILE
    existing = [p.name for p in (private_path, public_path) if p.exists()]
    if existing:
        raise KeyFileError(f"{out_dir} already holds {', '.join(existing)}: refusing to overwrite "
                           "(remove them first, or choose another folder)")
    out_dir.mkdir(parents=True, exist_ok=True)
    key = Ed25519PrivateKey.generate()
    private_pem = key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                    serialization.NoEncryption())
    public_pem = key.public_key().public_bytes(serialization.Encoding.PEM,
                                               serialization.PublicFormat.SubjectPublicKeyInfo)
    try:
        fd = os.open(private_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(private_pem)
        fd = os.open(public_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as fh:
            fh.write(public_pem)
    except FileExistsError as exc:
        raise KeyFileError(f"{exc.filename} appeared while writing the keys: refusing to overwrite") from exc
    except OSError as exc:
        raise KeyFileError(f"cannot write the keys into {out_dir}: {exc}") from exc
    return private_path, public_path


def load_private_key(path: Path) -> Ed25519PrivateKey:
    try:
        key = serialization.load_pem_private_key(Path(path).read_bytes(), password=None)
    except OSError as exc:
        raise KeyFileError(f"cannot read the signing key {path}: {exc}") from exc
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"{path} is not an unencrypted PEM private key: {exc}") from exc
    if not isinstance(key, Ed25519PrivateKey):
        raise KeyFileError(f"{path} holds a {type(key).__name__}, not an Ed25519 private key")
    return key


def load_public_key(path: Path) -> Ed25519PublicKey:
    try:
        key = serialization.load_pem_public_key(Path(path).read_bytes())
    except OSError as exc:
        raise KeyFileError(f"cannot read the verify key {path}: {exc}") from exc
    except (ValueError, TypeError) as exc:
        raise KeyFileError(f"{path} is not a PEM public key: {exc}") from exc
    if not isinstance(key, Ed25519PublicKey):
        raise KeyFileError(f"{path} holds a {type(key).__name__}, not an Ed25519 public key")
    return key


# --- signing and verifying ---------------------------------------------------------------------


class PlanSigner:
    """Signs serialized plans with the planner's private key."""

    def __init__(self, private_key: Ed25519PrivateKey) -> None:
        self._key = private_key

    @classmethod
    def from_file(cls, path: Path) -> PlanSigner:
        return cls(load_private_key(path))

    def sign(self, unsigned_plan: bytes) -> bytes:
        """The plan's bytes with its signature in the signature field (which must be empty)."""
        slot = signature_slot(unsigned_plan)
        if slot.signature:
            raise PlanBytesError(f"plan {slot.plan_id} already carries a signature")
        signature = self._key.sign(_signed_message(slot, bytes(unsigned_plan)))
        length = struct.pack("<I" if unsigned_plan[1] == 1 else ">I", len(signature))
        return unsigned_plan[:slot.length_offset] + length + signature + unsigned_plan[slot.end_offset:]


@dataclass(frozen=True)
class VerifierConfig:
    """How old (simulation seconds) an accepted plan may be, measured from its stamp."""

    max_age_s: float = 1.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_age_s) and self.max_age_s > 0):
            raise ValueError(f"max_age_s must be a positive finite number of seconds, got {self.max_age_s}")


class PlanVerifier:
    """Accepts only plans signed by the planner's key that are fresh and newer than any accepted.

    Mutable: it remembers the newest accepted stamp (replays) and counts rejections by reason."""

    def __init__(self, public_key: Ed25519PublicKey, config: VerifierConfig | None = None) -> None:
        self._key = public_key
        self.config = config or VerifierConfig()
        self.newest_stamp_ns: int | None = None
        self.accepted = 0
        self.rejected: Counter = Counter()

    @classmethod
    def from_file(cls, path: Path, config: VerifierConfig | None = None) -> PlanVerifier:
        return cls(load_public_key(path), config)

    def check(self, data: bytes, now_s: float | None) -> str | None:
        """None when the plan is accepted (and becomes the newest), else the counted reason.

        ``now_s``: the executor's current simulation time (None before it has any: no age check)."""
        reason = self._reason(data, now_s)
        if reason is not None:
            self.rejected[reason] += 1
        return reason

    def _reason(self, data: bytes, now_s: float | None) -> str | None:
        try:
            slot = signature_slot(data)
        except PlanBytesError:
            return REASON_MALFORMED
        if not slot.signature:
            return REASON_UNSIGNED
        if len(slot.signature) != SIGNATURE_BYTES:
            return REASON_FORGED
        try:
            self._key.verify(slot.signature, _signed_message(slot, _unsigned_bytes(data, slot)))
        except InvalidSignature:
            return REASON_FORGED
        if now_s is not None and now_s - slot.stamp_ns / _NS > self.config.max_age_s + 1e-9:
            return REASON_STALE
        if self.newest_stamp_ns is not None and slot.stamp_ns <= self.newest_stamp_ns:
            return REASON_REPLAYED
        self.newest_stamp_ns = slot.stamp_ns
        self.accepted += 1
        return None

    def counts(self) -> dict[str, int]:
        return {"accepted": self.accepted, **{r: int(self.rejected.get(r, 0)) for r in REJECTION_REASONS}}
