"""The base of every failure a user of ``asgpose`` can cause (imports nothing).

The commands report a :class:`UserError` as one line and exit 2 (``asgpose.cli_errors``);
each layer raises its own subclass (``config.ConfigError``, ``evaluate.EvalError``,
``asgexport.onnx_export.ExportError``), so the CLI catches them by class, without importing
the torch modules that define them.
"""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user: a config, a data path, a model file, an option value."""
