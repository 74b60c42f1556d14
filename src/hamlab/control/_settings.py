"""Building a controller's settings with one clear error on bad values."""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import ValidationError

from hamlab.errors import ConfigError
from hamlab.params.base import config_error

S = TypeVar("S")


def build(model: type[S], who: str, **values: Any) -> S:
    """``model(**values)`` with numbers coerced to float; a ValidationError becomes a
    :class:`ConfigError` naming the field, the value and the rule."""
    data = {k: float(v) if isinstance(v, int) and not isinstance(v, bool) else v for k, v in values.items()}
    try:
        return model.model_validate(data)  # type: ignore[attr-defined, no-any-return]
    except ValidationError as exc:
        raise config_error(exc, who) from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{who}: {exc}") from None
