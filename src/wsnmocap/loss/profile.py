"""Loss profiles: one short text per loss model.

Grammar (blanks around tokens are ignored; model names and keys are
case-insensitive; numbers use Python ``float``/``int`` syntax, e.g. ``0.1``,
``1e-3``; lists are ``;``-separated)::

    profile   := "none"
               | "bernoulli:" P                      ; also "bernoulli:p=" P
               | "ge:" "p=" P "," "r=" R ["," "loss_good=" G] ["," "loss_bad=" B]
               | "burst:" "at=" INT {";" INT} "," "packets=" INT {";" INT}
               | "lognormal:" "mu_on=" X "," "sigma_on=" S "," "mu_off=" X "," "sigma_off=" S
               | "trace:" FILE ["," "kind=" ("auto"|"flags"|"seq")] ["," "wrap=" BOOL]
                          ["," "length=" INT] ["," "modulus=" INT]

Keyword parameters may come in any order; each at most once. ``gilbert-elliott``
is accepted for ``ge``. BOOL is true/false/1/0/yes/no. FILE is the text up to
the first comma. See the model classes for meanings and valid ranges.

``model.to_string()`` writes the canonical form (``bernoulli:P``, keys in the
order above, defaults omitted, floats as Python ``repr``) and
``parse_profile(model.to_string()) == model``.
"""

from __future__ import annotations

from .models import (
    BernoulliLoss,
    BurstLoss,
    GilbertElliottLoss,
    LognormalLoss,
    LossModel,
    NoLoss,
)
from .trace import TraceLoss

__all__ = ["MODELS", "parse_profile"]

#: Profile name -> model class.
MODELS: dict[str, type[LossModel]] = {
    cls.name: cls
    for cls in (NoLoss, BernoulliLoss, GilbertElliottLoss, BurstLoss, LognormalLoss, TraceLoss)
}

_ALIASES = {"gilbert-elliott": "ge", "gilbert_elliott": "ge"}


def parse_profile(text: str) -> LossModel:
    """Loss model described by profile string ``text`` (grammar: module docstring).

    A ``LossModel`` passed in is returned unchanged. Raises ``ValueError``
    naming the bad part of the string or the bad parameter.
    """
    if isinstance(text, LossModel):
        return text
    if not isinstance(text, str):
        raise ValueError(f"profile must be a string, got {type(text).__name__}")
    name, _, body = text.partition(":")
    key = name.strip().lower()
    key = _ALIASES.get(key, key)
    if not key:
        raise ValueError(f"profile {text!r} names no loss model")
    cls = MODELS.get(key)
    if cls is None:
        raise ValueError(
            f"unknown loss model {name.strip()!r} in profile {text!r}; "
            f"expected one of {', '.join(MODELS)}"
        )
    try:
        return cls.from_params(body)
    except ValueError as exc:
        raise ValueError(f"bad loss profile {text!r}: {exc}") from None
