"""onnxruntime session options shared by the detector and the pose model."""

from __future__ import annotations

from collections.abc import Sequence

#: onnxruntime's worker threads busy-wait between ops by default. With the detector and
#: the pose model running in parallel (detect-ahead) on few cores, spinning threads steal
#: the cores the other session needs, so it is off (``--spinning`` turns it on: on an idle
#: machine it saves the threads' wake-up latency, which ``scripts/bench_app.py`` measures).
ALLOW_SPINNING = False

#: ``--ort-opt-level`` names -> ``onnxruntime.GraphOptimizationLevel`` member names.
#: ``all`` is onnxruntime's own default; ``layout`` exists from onnxruntime 1.2x on.
OPT_LEVELS = {
    "disable": "ORT_DISABLE_ALL",
    "basic": "ORT_ENABLE_BASIC",
    "extended": "ORT_ENABLE_EXTENDED",
    "layout": "ORT_ENABLE_LAYOUT",
    "all": "ORT_ENABLE_ALL",
}
DEFAULT_OPT_LEVEL = "all"

#: CPU flags (``/proc/cpuinfo``) of an int8 dot-product instruction: VNNI (AVX-512 or AVX) or
#: AMX. Without one, onnxruntime's u8 x s8 kernels multiply in 16 bits, which can saturate,
#: and the int8 file's accuracy was never measured there.
INT8_DOT_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")


def cpu_flags(cpuinfo: str = "/proc/cpuinfo") -> frozenset[str]:
    """The first processor's flags; empty where the file is absent (not Linux)."""
    try:
        with open(cpuinfo, encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_has_int8_dot(flags: frozenset[str] | None = None) -> bool:
    """Whether this CPU has an int8 dot product (:data:`INT8_DOT_FLAGS`)."""
    have = cpu_flags() if flags is None else flags
    return any(f in have for f in INT8_DOT_FLAGS)


def opt_level(name: str | None):
    """``--ort-opt-level`` -> ``onnxruntime.GraphOptimizationLevel``; None: ``all``. An unknown
    name, or one this onnxruntime lacks, is a usage error (exit code 2), one line."""
    import onnxruntime as ort

    from .errors import AppError, ExitCode

    key = (name or DEFAULT_OPT_LEVEL).strip().lower()
    member = getattr(ort.GraphOptimizationLevel, OPT_LEVELS.get(key, ""), None)
    if member is None:
        have = [k for k, v in OPT_LEVELS.items() if hasattr(ort.GraphOptimizationLevel, v)]
        raise AppError(ExitCode.USAGE, f"unknown onnxruntime graph optimisation level "
                                       f"'{name}' (one of {', '.join(have)})")
    return member


def session_options(threads: int = 0, spinning: bool | None = None,
                    optimization: str | None = None):
    """``onnxruntime.SessionOptions``: ``threads`` intra-op threads (0: onnxruntime's
    default), one inter-op thread, warnings silenced; ``spinning`` None: ALLOW_SPINNING
    (``session.intra_op.allow_spinning``); ``optimization``: an ``OPT_LEVELS`` name (None:
    ``all``)."""
    import onnxruntime as ort

    if spinning is None:
        spinning = ALLOW_SPINNING
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = opt_level(optimization)
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    return opts


#: Short names accepted for onnxruntime's execution providers (``--provider cuda``); any
#: full name (``CUDAExecutionProvider``) is accepted as well.
PROVIDER_ALIASES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "rocm": "ROCMExecutionProvider",
    "migraphx": "MIGraphXExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
    "directml": "DmlExecutionProvider",
    "dml": "DmlExecutionProvider",
    "coreml": "CoreMLExecutionProvider",
    "qnn": "QNNExecutionProvider",
    "xnnpack": "XnnpackExecutionProvider",
    "webgpu": "WebGpuExecutionProvider",
}
CPU_PROVIDER = "CPUExecutionProvider"


def resolve_providers(spec: str | Sequence[str] | None) -> list[str]:
    """``--provider`` (comma-separated names, or a list) -> onnxruntime provider names, in
    order of preference, with the CPU provider last (onnxruntime runs there the nodes the
    others cannot). None or empty: CPU only. A provider this onnxruntime lacks is a usage
    error (exit code 2), one line."""
    import onnxruntime as ort

    from .errors import AppError, ExitCode

    names = spec.split(",") if isinstance(spec, str) else list(spec or [])
    names = [n.strip() for n in names if n.strip()]
    available = ort.get_available_providers()
    by_lower = {p.lower(): p for p in available}
    out: list[str] = []
    for n in names:
        full = PROVIDER_ALIASES.get(n.lower(), by_lower.get(n.lower(), n))
        if full not in available:
            raise AppError(ExitCode.USAGE,
                           f"execution provider '{n}' is not available in this onnxruntime "
                           f"{ort.__version__} (available: {', '.join(available)}); install "
                           f"the onnxruntime package built for it")
        if full not in out:
            out.append(full)
    if CPU_PROVIDER not in out:
        out.append(CPU_PROVIDER)
    return out


def check_providers(session, providers: Sequence[str], what: str) -> None:
    """The first provider asked for must be the one the session runs on: onnxruntime falls
    back to the CPU silently when, say, CUDA's libraries are missing."""
    from .errors import AppError, ExitCode

    got = session.get_providers()
    if providers and providers[0] not in got:
        raise AppError(ExitCode.USAGE,
                       f"execution provider {providers[0]} failed to start for the {what} "
                       f"(onnxruntime runs it on {', '.join(got)}); check that provider's "
                       "libraries")
