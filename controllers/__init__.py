"""Controller plug-in API and built-in controllers (see :mod:`smoothturn.controllers.base`)."""
from .base import (
                   BUILTINS,
                   DEFAULT_EVAL_CONTROLLERS,
                   ENTRY_POINT_GROUP,
                   TAKES_ARG,
                   Commands,
                   Controller,
                   Limp,
                   Stand,
                   UnknownControllerError,
                   available,
                   load_builtin_modules,
                   make,
                   register,
)

__all__ = ["BUILTINS", "DEFAULT_EVAL_CONTROLLERS", "ENTRY_POINT_GROUP", "TAKES_ARG", "Commands", "Controller", "Limp",
           "Stand", "UnknownControllerError", "available", "load_builtin_modules", "make", "register"]
