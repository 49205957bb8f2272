"""Which precision a training run computes in, chosen for the processor under it.

bf16 autocast pays only where the hardware multiplies bf16 natively: on an Intel Xeon with
AMX it ran a training step several times faster than fp32, while on an AMD EPYC with AVX2
only it ran 12x slower (oneDNN emulates it). So ``amp: auto`` asks the CPU, on every start
and every resume (a resumed run may land on another machine), and the run logs the answer.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

#: /proc/cpuinfo flags of native bf16 matrix arithmetic.
BF16_FLAGS = ("amx_bf16", "avx512_bf16")


@dataclass(frozen=True)
class Precision:
    """The choice and the reason it was made (one line for the log)."""

    bf16: bool
    channels_last: bool
    reason: str

    @property
    def name(self) -> str:
        return "bf16" if self.bf16 else "fp32"


def cpu_flags(cpuinfo: str | Path = "/proc/cpuinfo") -> set[str] | None:
    """The CPU's feature flags (the first processor's), or None where they cannot be read."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return set(value.split())
    return None


def native_bf16(flags: set[str] | None) -> tuple[bool, str]:
    """``(bf16 is native, why)`` from a CPU's flags."""
    if flags is None:
        return False, "CPU flags unreadable: fp32"
    have = [f for f in BF16_FLAGS if f in flags]
    if have:
        return True, f"CPU has {'+'.join(have)}: bf16 autocast"
    return False, f"CPU lacks {' and '.join(BF16_FLAGS)}: fp32 (bf16 would be emulated)"


def choose(amp: bool | str | None, channels_last: bool | str | None, device_type: str,
           flags: set[str] | None = None) -> Precision:
    """Resolve ``train.amp`` / ``train.channels_last`` ("auto", None, or a bool) for a device.

    ``flags``: the CPU's (default: read from /proc/cpuinfo when needed). Channels-last follows
    the precision under "auto": it is what oneDNN's bf16 convolutions want.
    """
    if isinstance(amp, bool):
        bf16, reason = amp, f"train.amp: {str(amp).lower()} (forced)"
    elif device_type == "cuda":
        bf16, reason = True, "CUDA device: bf16 autocast"
    else:
        bf16, reason = native_bf16(cpu_flags() if flags is None else flags)
    cl = channels_last if isinstance(channels_last, bool) else bf16
    return Precision(bf16, cl, reason)
