"""USD validation of composed stages, through `pxr.UsdValidation` (all registered validators)."""

from __future__ import annotations

from pxr import Usd, UsdValidation


def validation_errors(stage: Usd.Stage) -> list[str]:
    """Sorted one-line 'Validator: message' strings for every error-level finding."""
    registry = UsdValidation.ValidationRegistry()
    context = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    found = []
    for error in context.Validate(stage):
        if error.GetType() == UsdValidation.ValidationErrorType.Error:
            found.append(f"{error.GetName()}: {' '.join(error.GetMessage().split())}")
    return sorted(set(found))


def added_errors(source: Usd.Stage, result: Usd.Stage) -> list[str]:
    """Errors the result has that the source did not already have."""
    before = set(validation_errors(source))
    return [e for e in validation_errors(result) if e not in before]
