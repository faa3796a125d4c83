"""Registers RT-1 with LeRobot as soon as LeRobot's policy factory is imported.

It also shortens one LeRobot warning (``_OneLineTorchcodecWarning``). LeRobot's command lines discover
plugins by distribution name, but library calls such as
``lerobot.policies.factory.get_policy_class("rt1")`` do not. The ``lerobot_rt1_autoload.pth`` file
installed next to this module imports it at interpreter start; it only adds an import hook (cheap),
and ``lerobot_rt1`` itself is imported right after ``lerobot.policies.factory`` has loaded.
"""

from __future__ import annotations

import importlib.abc
import importlib.util
import logging
import sys

_TRIGGER = "lerobot.policies.factory"


class _Loader(importlib.abc.Loader):
    def __init__(self, inner: importlib.abc.Loader):
        self._inner = inner

    def create_module(self, spec):
        return self._inner.create_module(spec)

    def exec_module(self, module):
        self._inner.exec_module(module)
        try:
            importlib.import_module("lerobot_rt1")
        except Exception:  # never break LeRobot itself
            logging.getLogger(__name__).exception("Could not register the RT-1 policy plugin")


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != _TRIGGER:
            return None
        sys.meta_path.remove(self)  # one shot; also avoids recursing into ourselves
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.loader is not None:
            spec.loader = _Loader(spec.loader)
        return spec


class _OneLineTorchcodecWarning(logging.Filter):
    """LeRobot warns, once per process, that torchcodec cannot be loaded (no FFmpeg libraries) and that it
    decodes with PyAV instead, quoting every library it tried: ~60 lines before a command's first output.
    The warning keeps its first and last line, once per process."""

    said = False

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        if "torchcodec" in message and message.count("\n") > 2:
            if self.said:  # LeRobot repeats it for every dataset it opens
                return False
            self.said = True
            lines = message.strip().splitlines()
            record.msg, record.args = f"{lines[0]} [...] {lines[-1].replace(' (see the error above)', '')}", None
        return True


def install() -> None:
    logging.getLogger("lerobot.utils.import_utils").addFilter(_OneLineTorchcodecWarning())
    if _TRIGGER in sys.modules or any(isinstance(f, _Finder) for f in sys.meta_path):
        return
    sys.meta_path.insert(0, _Finder())


install()
