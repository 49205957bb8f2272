"""onnxruntime session options shared by the detector and the pose model."""

from __future__ import annotations

#: onnxruntime's worker threads busy-wait between ops by default. With the detector and
#: the pose model running in parallel (detect-ahead) on few cores, spinning threads steal
#: the cores the other session needs, so it is off.
ALLOW_SPINNING = False


def session_options(threads: int = 0, spinning: bool | None = None):
    """``onnxruntime.SessionOptions``: ``threads`` intra-op threads (0: onnxruntime's
    default), one inter-op thread, warnings silenced; ``spinning`` None: ALLOW_SPINNING."""
    import onnxruntime as ort

    if spinning is None:
        spinning = ALLOW_SPINNING
    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    opts.intra_op_num_threads = int(threads)
    opts.inter_op_num_threads = 1
    opts.add_session_config_entry("session.intra_op.allow_spinning", "1" if spinning else "0")
    return opts
