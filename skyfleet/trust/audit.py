"""Hash-commitment audit of the off-chain continuous parameters (paper Sec. IV-C).

Commitment phase: the provider puts H(params ‖ salt) on chain with the offloading decision
(`CommitmentTx`); the plaintext (allocated CPU frequency f_alloc, transmit power) and the salt go
to the requester off-chain. Verification phase: after completion the requester infers the CPU
frequency the provider really spent from the observed computing time, f_obs = D_k·C_k / t_comp,
and puts the opened commitment and its observation in the feedback record. Every replica then
re-checks deterministically: the opening must match the commitment, and f_obs must reach the
committed f_alloc within a tolerance. A mismatch is a verified lie → severe deduction.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from skyfleet.trust.identity import sha256

SALT_BYTES = 16
AUDIT_TOLERANCE = 0.10
"""Relative shortfall of the inferred CPU frequency tolerated before a lie is declared
(timer jitter, queueing not visible to the requester). Not a TrustConfig field yet."""


@dataclass(frozen=True)
class CommittedParams:
    """The negotiated continuous parameters a provider commits to."""

    f_alloc_hz: float
    p_tx_w: float

    def encode(self) -> bytes:
        return struct.pack(">dd", self.f_alloc_hz, self.p_tx_w)


def commitment(params: CommittedParams, salt: bytes) -> bytes:
    """H(params ‖ salt), 32 bytes."""
    if len(salt) != SALT_BYTES:
        raise ValueError(f"salt must be {SALT_BYTES} bytes, got {len(salt)}")
    return sha256(b"SKYCMT1" + params.encode() + salt)


def infer_cpu_hz(cycles: float, t_compute_s: float) -> float:
    """The CPU frequency that explains a computing time: f = D_k·C_k / t_comp."""
    return cycles / t_compute_s if t_compute_s > 0 else float("inf")


def audit(
    commit: bytes,
    params: CommittedParams,
    salt: bytes,
    cycles: float,
    t_compute_s: float,
    tolerance: float = AUDIT_TOLERANCE,
) -> str:
    """'ok', 'bad-opening' (the revealed params do not open the commitment) or 'lie'
    (the observed speed is below the committed CPU frequency beyond the tolerance)."""
    if commitment(params, salt) != commit:
        return "bad-opening"
    if infer_cpu_hz(cycles, t_compute_s) < (1.0 - tolerance) * params.f_alloc_hz:
        return "lie"
    return "ok"
