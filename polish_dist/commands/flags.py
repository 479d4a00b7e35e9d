"""How a command declares its flags: one ``--set`` for config overrides, and flags generated
from a config section's fields (so a study's flags never drift from the config)."""

from __future__ import annotations

import argparse
from pathlib import Path


def config_field(dotted: str):
    """The type and default of config key ``section.key``."""
    import dataclasses
    import typing

    from polish_dist.config import Config

    section, key = dotted.split(".")
    cls = typing.get_type_hints(Config)[section]
    (f,) = [f for f in dataclasses.fields(cls) if f.name == key]
    hint = typing.get_type_hints(cls)[key]
    kind = next((t for t in (int, float, str) if t is hint or t in typing.get_args(hint)), str)
    default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
    return kind, default


def parse_bool(text: str) -> bool:
    if text.lower() in ("true", "yes", "1", "on"):
        return True
    if text.lower() in ("false", "no", "0", "off"):
        return False
    raise argparse.ArgumentTypeError(f"{text!r}: expected true or false")


def add_section_flags(parser: argparse.ArgumentParser, section: str,
                      defaults: dict | None = None) -> None:
    """A ``--name`` flag for every key of a config section, generated from its fields (so a
    study's flags never drift from the config), plus ``--config`` and ``--set``; each flag
    sets ``section.name``. ``defaults``: the study's own starting values where they differ
    from the config's, shown in the help."""
    import dataclasses
    import typing

    from polish_dist.config import Config

    cls = typing.get_type_hints(Config)[section]
    hints = typing.get_type_hints(cls)
    # (SUPPRESS: absent unless given, so the help shows no "default: None")
    parser.add_argument("--config", default=argparse.SUPPRESS,
                        help=f"a YAML config whose {section} section the study starts from")
    add_set_flag(parser)
    for f in dataclasses.fields(cls):
        hint = hints[f.name]
        kind = parse_bool if hint is bool else next(
            (t for t in (int, float, str) if t is hint or t in typing.get_args(hint)), str)
        default = (defaults or {}).get(f.name, f.default)
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind,
                            default=argparse.SUPPRESS, dest=f"{section}__{f.name}", metavar=f.name.upper(),
                            help=f"sets {section}.{f.name} (here: {default})")


def section_overrides(args, section: str, defaults: dict | None = None) -> list:
    """The study's defaults, then ``--set``, then the generated flags (which win), as
    overrides for ``load_config``."""
    out = [(f"{section}.{k}", v) for k, v in (defaults or {}).items()]
    out += list(getattr(args, "set", None) or [])
    prefix = f"{section}__"
    out += [(f"{section}.{name[len(prefix):]}", value) for name, value in vars(args).items()
            if name.startswith(prefix) and value is not None]
    return out


def add_set_flag(parser, example: str = "") -> None:
    """``--set SECTION.KEY=VALUE``, repeatable: the one way every command takes config
    overrides (``args.set``: None unless given)."""
    parser.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE",
                        help="override a config value (repeatable)" + (
                            f", e.g. {example}" if example else ""))


def default_config(env_id: str) -> str:
    """The shipped config of an env: ``configs/<name>.yaml``."""
    return str(Path("configs") / f"{env_id.split('-')[0].lower()}.yaml")
