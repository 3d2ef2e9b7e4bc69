"""Controller plug-in API and built-in controllers (see :mod:`smoothturn.controllers.base`)."""
from .base import (
                   BUILTINS,
                   DEFAULT_EVAL_CONTROLLERS,
                   ENTRY_POINT_GROUP,
                   Commands,
                   Controller,
                   Limp,
                   Stand,
                   UnknownControllerError,
                   available,
                   make,
                   register,
)

__all__ = ["BUILTINS", "DEFAULT_EVAL_CONTROLLERS", "ENTRY_POINT_GROUP", "Commands", "Controller", "Limp", "Stand",
           "UnknownControllerError", "available", "make", "register"]
