"""The model card: a JSON file next to ``model.onnx`` that says what the model expects.

``model.onnx`` -> ``model.card.json``. The runtime refuses a card whose observation layout it
cannot produce. No torch here: the onboard runtime reads cards too.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from ugv_stack.errors import ModelError
from ugv_stack.perception.tracker import MAX_RANGE_M as TRACKER_MAX_RANGE_M
from ugv_stack.policy.observation import DEFAULT_LAYOUT, ObservationLayout

CARD_SCHEMA = 1


def card_path(model_path: str | Path) -> Path:
    p = Path(model_path)
    return p.with_name(p.stem + ".card.json")


def read_card(model_path: str | Path) -> dict:
    cp = card_path(model_path)
    if not cp.is_file():
        raise ModelError(f"{cp}: model card not found (expected next to the model)")
    try:
        card = json.loads(cp.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ModelError(
            f"{cp}: model card is not valid JSON ({e.msg if hasattr(e, 'msg') else e})"
        ) from None
    if not isinstance(card, dict) or card.get("schema") != CARD_SCHEMA:
        raise ModelError(
            f"{cp}: unknown model card schema {card.get('schema') if isinstance(card, dict) else None!r}"
        )
    return card


def card_layout(card: dict, where: str = "model card") -> ObservationLayout:
    try:
        return ObservationLayout.from_dict(card["observation"])
    except (KeyError, TypeError, ValueError) as e:
        raise ModelError(f"{where}: bad observation layout ({e})") from None


MAX_PEOPLE_SLOTS = 8
# Upper bounds of a conflict layout's settings that the runtime accepts (all must be > 0).
CONFLICT_LIMITS = {
    "conflict_horizon_s": 30.0,  # [s]
    "conflict_norm_m": 30.0,  # [m]
    "people_range_m": TRACKER_MAX_RANGE_M,  # [m] the tracker clusters returns up to this
}


def runtime_layout(card_lay: ObservationLayout, where: str = "model card") -> ObservationLayout:
    """The layout the onboard runtime produces for a card: the default sectors and scaling,
    with the card's number of people slots (0 to ``MAX_PEOPLE_SLOTS``), walkway entries,
    conflict entries (their horizon, normalisation and people range as the card has them) and
    motion entries."""
    k = card_lay.people_k
    if isinstance(k, bool) or not isinstance(k, int) or not 0 <= k <= MAX_PEOPLE_SLOTS:
        raise ModelError(
            f"{where}: observation layout: people_k must be an integer 0..{MAX_PEOPLE_SLOTS}, "
            f"got {k!r}"
        )
    ww = card_lay.walkway
    if not isinstance(ww, bool):
        raise ModelError(f"{where}: observation layout: walkway must be true or false, got {ww!r}")
    lay = DEFAULT_LAYOUT.with_people(k).with_walkway(ww)
    cf = card_lay.conflict
    if not isinstance(cf, bool):
        raise ModelError(f"{where}: observation layout: conflict must be true or false, got {cf!r}")
    mo = card_lay.motions
    if not isinstance(mo, bool):
        raise ModelError(f"{where}: observation layout: motions must be true or false, got {mo!r}")
    if mo and not cf:
        raise ModelError(
            f"{where}: observation layout: motions needs the conflict entries (their people "
            "range and normalisation)"
        )
    mc = card_lay.motion_contacts
    if not isinstance(mc, bool):
        raise ModelError(
            f"{where}: observation layout: motion_contacts must be true or false, got {mc!r}"
        )
    if mc and not mo:
        raise ModelError(
            f"{where}: observation layout: motion_contacts needs the motion entries (motions)"
        )
    if not cf:
        return lay
    for name, hi in CONFLICT_LIMITS.items():
        v = getattr(card_lay, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v <= hi:
            raise ModelError(
                f"{where}: observation layout: {name} must be in (0, {hi:g}], got {v!r}"
            )
    cw = card_lay.conflict_walkways
    if not isinstance(cw, bool):
        raise ModelError(
            f"{where}: observation layout: conflict_walkways must be true or false, got {cw!r}"
        )
    conf = {k: float(getattr(card_lay, k)) for k in CONFLICT_LIMITS}
    lay = lay.with_conflict(True, walkways=cw).with_motions(mo).with_motion_contacts(mc)
    return replace(lay, **conf)


def check_layout(card: dict, expected: ObservationLayout, where: str = "model card") -> None:
    """Raise ModelError naming the first field where the card and the runtime disagree."""
    got = card_layout(card, where)
    for k, v in expected.to_dict().items():
        gv = getattr(got, k)
        if (isinstance(v, float) and abs(gv - v) > 1e-6) or (not isinstance(v, float) and gv != v):
            raise ModelError(
                f"{where}: observation layout mismatch: {k} is {gv!r} in the card, the runtime "
                f"produces {v!r}"
            )


def write_card(model_path: str | Path, card: dict) -> Path:
    cp = card_path(model_path)
    cp.write_text(json.dumps(dict(card, schema=CARD_SCHEMA), indent=2, sort_keys=False) + "\n")
    return cp
