"""An ONNX file's ``metadata_props`` and atomic saving, without torch: the tools that only
edit or read exported files (``asgexport.confidence``, ``asgexport.points``) and the
runtime-only tests use these."""

from __future__ import annotations

from pathlib import Path

from asgpose.atomic import atomic_path


def set_metadata(proto, meta: dict[str, str]) -> None:
    """Set each ``meta`` key in ``proto.metadata_props`` (replacing its value if present)."""
    existing = {p.key: p for p in proto.metadata_props}
    for k, v in meta.items():
        if k in existing:
            existing[k].value = v
        else:
            p = proto.metadata_props.add()
            p.key, p.value = k, v


def save_model_atomic(proto, out_path: str | Path) -> Path:
    """``onnx.save`` through a temporary sibling renamed into place."""
    import onnx

    out = Path(out_path)
    with atomic_path(out) as tmp:
        onnx.save(proto, str(tmp))
    return out


def read_metadata(path: str | Path) -> dict[str, str]:
    """``metadata_props`` of an ONNX file as a dict."""
    import onnx

    proto = onnx.load(str(path), load_external_data=False)
    return {p.key: p.value for p in proto.metadata_props}
