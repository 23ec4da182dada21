"""``ugv-stack field check|generate``: validate a field map or write a generated one."""

from __future__ import annotations

import argparse
import json

from ugv_stack.commands.argtypes import nonneg_int


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("field", help="validate or generate field maps")
    fsub = p.add_subparsers(dest="field_cmd", metavar="ACTION", required=True)
    c = fsub.add_parser("check", help="validate a field YAML file")
    c.add_argument("path")
    c.add_argument("--json", action="store_true", help="print a JSON summary")
    c.set_defaults(func=_check)
    g = fsub.add_parser("generate", help="write a seeded procedural field as YAML")
    g.add_argument("--seed", type=nonneg_int, required=True)
    g.add_argument("--out", required=True)
    g.add_argument("--json", action="store_true", help="print a JSON summary")
    g.set_defaults(func=_generate)


def _summary(fm) -> dict:
    return {
        "name": fm.name,
        "size_m": list(fm.size),
        "crop_rows": len(fm.crop_rows),
        "plants": int(len(fm.plants)),
        "stones": len(fm.stones),
        "people": len(fm.people),
        "datum": None if fm.datum is None else {"lat": fm.datum.lat, "lon": fm.datum.lon},
    }


def _check(a: argparse.Namespace) -> int:
    from ugv_stack.field import load_field

    s = _summary(load_field(a.path))
    print(
        json.dumps(s)
        if a.json
        else f"{a.path}: ok ({s['plants']} plants in {s['crop_rows']} rows, {s['stones']} stones, {s['people']} people)"
    )
    return 0


def _generate(a: argparse.Namespace) -> int:
    from ugv_stack.fieldgen import generate_field

    fm = generate_field(a.seed)
    fm.save(a.out)
    s = _summary(fm)
    print(
        json.dumps({"wrote": str(a.out), **s})
        if a.json
        else f"wrote {a.out}: {s['plants']} plants in {s['crop_rows']} rows, {s['stones']} "
        f"stones, {s['people']} people"
    )
    return 0
