"""`peglab --help`: the config groups and their options, every key with its default and its YAML comment, the
subcommands and a few examples, read from conf/ as text.

Hydra's own `--help` prints the composed config without the YAML's comments (the comments are the documentation
of each key) and lists group options alphabetically (`net: 128, 16, 256, ...`). This module reads the YAML files
themselves: `parse` is a small line parser for the subset conf/ uses (`key: value  # comment` lines, nesting by
indentation, comment lines continuing the key above them, block lists and block scalars skipped), so the help
needs neither Hydra nor torch and prints in a fraction of a second. `peglab --help algo=cppo` (any `group=option`,
`experiment=...` included) lists the keys of those options. `peglab --cfg job ...` prints the composed,
typed config (Hydra's; its other flags: `peglab --hydra-help`).
"""

from __future__ import annotations

import re
import shutil
import textwrap
from dataclasses import dataclass, field, replace
from pathlib import Path

import yaml

from peglab.locations import conf_dir

HELP_FLAGS = ("--help", "-h")
# after the top-level keys; then config.yaml's own sections
SECTION_ORDER = ("env", "algo", "net", "scale", "speedups")
EXAMPLES = (
    ("peglab algo=cppo net=64 seed=3", "one cell: outputs/default/tiny/cppo-net64c64-seed3/"),
    ("peglab -m seed=0,1 algo.lr=1e-4,3e-4", "a sweep: 4 cells, one folder each, then their status table"),
    ("peglab experiment=stability scale=quick -m", "a paper preset (conf/experiment/stability.yaml), all its cells"),
    ("peglab status outputs", "where each cell of every sweep under outputs/ stands (launches nothing)"),
    ("peglab --cfg job algo=cppo", "the composed config, typed and resolved (Hydra's flags: --hydra-help)"),
)

_SENTENCE_END = re.compile(r"\.\s+(?=[A-Z`(\[])")  # not `Fig. 1(a)`: a sentence goes on with a capital
_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>\"[^\"]*\"|'[^']*'|[^\s#'\"\-][^:#]*?)\s*:(?:\s+(?P<rest>.*))?$")


@dataclass
class Entry:
    key: str  # dotted, from the file's root: "shift.tau_rel"
    value: str | None  # the value's YAML text as written; None for a section (its keys are the lines below)
    comment: str = ""  # the inline comment and the comment lines continuing it, joined


@dataclass
class YamlText:
    header: list[str] = field(default_factory=list)  # the comment lines before the first key, without `# `
    entries: dict[str, Entry] = field(default_factory=dict)  # in file order


def split_comment(text: str) -> tuple[str, str]:
    """`0.002  # s, 500 Hz` -> ('0.002', 's, 500 Hz'): a `#` outside quotes, at the start or after a blank."""
    quote = ""
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or text[i - 1].isspace()):
            return text[:i].strip(), text[i + 1:].strip()
    return text.strip(), ""


def parse(text: str) -> YamlText:
    """The keys, raw values and comments of a YAML file as conf/ writes them (see the module docstring)."""
    doc = YamlText()
    stack: list[tuple[int, str]] = []  # the open sections: (indent, key)
    last: Entry | None = None  # the entry a more indented comment line continues
    last_indent = 0
    block = -1  # inside a block scalar (`key: |`): its key's indent; its lines are text, not keys
    for line in text.splitlines():
        stripped = line.strip()
        indent = len(line) - len(line.lstrip(" "))
        if block >= 0:
            if not stripped or indent > block:
                continue
            block = -1
        if not stripped:
            last = None
            continue
        if stripped.startswith("#"):
            note = stripped[1:].strip()
            if not doc.entries and not stack:
                doc.header.append(note)
            elif last is not None and indent > last_indent:
                last.comment = f"{last.comment} {note}".strip()
            continue
        m = _KEY_LINE.match(line)
        if m is None:  # a block list item (`- env: peg`) or a continued flow value
            last = None
            continue
        key = m["key"].strip("\"'")
        value, comment = split_comment(m["rest"] or "")
        while stack and stack[-1][0] >= indent:
            stack.pop()
        dotted = ".".join([k for _, k in stack] + [key])
        entry = Entry(dotted, value or None, comment)
        doc.entries[dotted] = entry
        if not value:
            stack.append((indent, key))
        elif value[0] in "|>":
            block = indent
        last, last_indent = entry, indent
    return doc


def natural_key(option: str) -> tuple:
    """Options named by numbers in numeric order (16, 32, ..., 512, 512c32), the others alphabetically after."""
    m = re.match(r"^(\d+)(.*)$", option)
    return (0, int(m[1]), m[2]) if m else (1, 0, option)


@dataclass
class Option:
    group: str
    name: str
    path: Path
    doc: YamlText
    defaults: list  # the file's `defaults:` list, as YAML reads it
    sweeps: dict  # a preset's `hydra.sweeper.params`: what `-m` sweeps

    @property
    def summary(self) -> str:
        """The leading comment's first line (its first sentence where that ends on the line), without the
        option's name repeated in front (`16: 3 hidden layers ...` -> `3 hidden layers ...`)."""
        lines = [ln for ln in self.doc.header if ln and not ln.startswith("@package")]
        if not lines:
            return ""
        first = lines[0].removeprefix(f"{self.name}: ")
        end = _SENTENCE_END.search(first)
        if end:
            return first[:end.start() + 1]
        return first if first.endswith(".") or len(lines) == 1 else f"{first} ..."


def options(root: Path) -> dict[str, dict[str, Option]]:
    """Every config group under `root` (a folder of YAML files) and its options, each in natural order."""
    groups: dict[str, dict[str, Option]] = {}
    for folder in sorted(p for p in root.iterdir() if p.is_dir() and any(p.glob("*.yaml"))):
        opts = {}
        for path in sorted(folder.glob("*.yaml"), key=lambda p: natural_key(p.stem)):
            text = path.read_text()
            loaded = yaml.safe_load(text) or {}
            params = ((loaded.get("hydra") or {}).get("sweeper") or {}).get("params") or {}
            opts[path.stem] = Option(folder.name, path.stem, path, parse(text), loaded.get("defaults") or [], params)
        groups[folder.name] = opts
    return groups


def group_choices(config_defaults: list) -> dict[str, str | None]:
    """config.yaml's defaults list -> {group: option} (`experiment: null` -> None)."""
    out: dict[str, str | None] = {}
    for item in config_defaults:
        if isinstance(item, dict):
            for group, option in item.items():
                out[str(group)] = None if option is None else str(option)
    return out


def chosen(argv: list[str], defaults: dict[str, str | None], groups: dict[str, dict[str, Option]]) -> dict:
    """The group options `peglab --help group=option ...` asks for, over config.yaml's defaults and the
    experiment's `override /group: option` lines (the command line wins, as in Hydra)."""
    picked = {}
    for arg in argv:
        key, sep, value = arg.lstrip("+").partition("=")
        if sep and key in groups:  # a sweep's list (`net=32,64`): each checked, the first shown
            values = [v.strip("'\"") for v in value.split(",")]
            for v in values:
                if v not in groups[key]:
                    raise ValueError(f"{key}={v} is not an option of the {key} group; allowed: "
                                     + ", ".join(groups[key]))
            picked[key] = values[0]
    choices = {**defaults, **picked}
    if choices.get("experiment"):
        for item in groups["experiment"][choices["experiment"]].defaults:
            for key, value in (item.items() if isinstance(item, dict) else ()):
                group = str(key).removeprefix("override ").strip("/")
                if group in groups and group not in picked:
                    choices[group] = str(value)
    return choices


def option_entries(option: Option, groups: dict[str, dict[str, Option]]) -> dict[str, Entry]:
    """An option's keys after its own defaults list (`- ppo_tc`, then `_self_`): a key set again keeps the
    comment of the file it came from when the later file gives none."""
    merged: dict[str, Entry] = {}
    own = dict(option.doc.entries)
    items = option.defaults or ["_self_"]
    if "_self_" not in items:
        items = [*items, "_self_"]
    for item in items:
        if item == "_self_":
            layer = own
        elif isinstance(item, str) and item in groups[option.group]:
            layer = option_entries(groups[option.group][item], groups)
        else:
            continue  # `override /group: x` lines: handled by `chosen`
        for key, entry in layer.items():
            before = merged.get(key)
            merged[key] = replace(entry, comment=entry.comment or (before.comment if before else ""))
    return {k: e for k, e in merged.items() if k != "defaults" and not k.startswith("defaults.")}


def _unset_sections(group: str, choice: str, groups: dict[str, dict[str, Option]]) -> dict[str, Entry]:
    """The sections (and optional keys) other options of the group set and this one leaves null in the schema
    (`algo.constraint` is C-PPO's, `algo.pi` the PI controller's, `scale.arms` workstation's), each naming the
    options that set it. The env group's options are tasks, each with its own schema: another's keys are not null
    in this one's, they do not exist."""
    if group == "env":
        return {}
    mine = {k.split(".")[0] for k in option_entries(groups[group][choice], groups)}
    setters: dict[str, list[str]] = {}
    for name, opt in groups[group].items():
        for key in option_entries(opt, groups):
            if "." not in key and key not in mine:
                setters.setdefault(key, []).append(name)
    return {f"{group}.{key}": Entry(f"{group}.{key}", "null", f"set by {group}={', '.join(names)} (peglab --help "
                                    f"{group}={names[0]} lists it)") for key, names in setters.items()}


def dataclass_entries(prefix: str, cls: type) -> dict[str, Entry]:
    """A config section whose defaults live in a dataclass (`algo.constraint`: peglab.algos.cppo's
    ConstraintConfig), as help entries: each field's default as YAML, and the comment beside it in the source
    (with the comment lines continuing it)."""
    import dataclasses
    import inspect

    comments: dict[str, str] = {}
    last = None
    for line in inspect.getsource(cls).splitlines():
        m = re.match(r"\s+(\w+): [^#]*?(?:#\s?(.*))?$", line)
        if m and not line.strip().startswith("#"):
            last = m.group(1)
            comments[last] = (m.group(2) or "").strip()
        elif last and (c := re.match(r"\s+#\s?(.*)$", line)):
            comments[last] = f"{comments[last]} {c.group(1).strip()}".strip()
        else:
            last = None
    out = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        text = yaml.safe_dump(default, default_flow_style=True).strip().removesuffix("...").strip()
        out[f"{prefix}.{f.name}"] = Entry(f"{prefix}.{f.name}", text, comments.get(f.name, ""))
    return out


def _dataclass_sections(flat: dict[str, Entry]) -> dict[str, Entry]:
    """`flat` with each algo section a registered dataclass holds expanded into its keys, after the section's own
    line: the values the composed config sets kept, the others the dataclass's defaults."""
    from peglab.algos import SECTIONS  # torch-free

    out: dict[str, Entry] = {}
    for key, e in flat.items():
        if key.startswith("algo.") and key.count(".") >= 2 and key.split(".")[1] in SECTIONS:
            continue  # placed below, with the rest of its section
        out[key] = e
        section = key.split(".")[1] if key.startswith("algo.") and key.count(".") == 1 else None
        if section in SECTIONS and e.value != "null":
            for sub, entry in dataclass_entries(key, SECTIONS[section]).items():
                given = flat.get(sub)
                out[sub] = replace(given, comment=given.comment or entry.comment) if given else entry
    return out


def keys(choices: dict, config: YamlText, groups: dict[str, dict[str, Option]]) -> dict[str, list[Entry]]:
    """The composed keys, as sections: '' (the top-level keys), each group's, then config.yaml's own sections,
    each entry keyed by its full dotted name; an experiment preset's keys replace what they set."""
    own = {k: e for k, e in config.entries.items() if k.split(".")[0] not in ("defaults", "hydra")}
    flat: dict[str, Entry] = {}
    for group in SECTION_ORDER:
        if choices.get(group):
            for key, e in option_entries(groups[group][choices[group]], groups).items():
                flat[f"{group}.{key}"] = replace(e, key=f"{group}.{key}")
            flat.update(_unset_sections(group, choices[group], groups))
    flat.update(own)
    if choices.get("experiment"):
        for key, e in option_entries(groups["experiment"][choices["experiment"]], groups).items():
            if key.split(".")[0] != "hydra":
                before = flat.get(key)
                flat[key] = replace(e, comment=e.comment or (before.comment if before else ""))
    flat = _dataclass_sections(flat)
    sections: dict[str, list[Entry]] = {"": []}
    for group in SECTION_ORDER:
        sections[group] = []
    for key, e in flat.items():
        top = key.split(".")[0]
        if "." not in key and e.value is not None:
            sections[""].append(e)
        else:
            sections.setdefault(top, []).append(e)
    return {k: v for k, v in sections.items() if v}


def _rows(rows: list[tuple[str, str]], width: int, indent: str = "  ", col: int = 0) -> list[str]:
    """Two columns, the second (from `col`, else just after the longest first one up to a cap) wrapped to the
    width with a hanging indent; a first column too long for `col` puts its text on the next line."""
    col = col or min(max((len(a) for a, _ in rows), default=0), 36) + len(indent) + 2
    wrap = max(width - col, 30)
    out = []
    for left, text in rows:
        lines = textwrap.wrap(text, wrap, break_on_hyphens=False, break_long_words=False) or [""]
        head = f"{indent}{left}"
        if len(head) + 2 > col:  # a long key=value: its comment starts on the next line
            out.append(head)
            head = ""
        out.append(f"{head:<{col}}{lines[0]}".rstrip())
        out += [" " * col + line for line in lines[1:]]
    return out


def render(argv: list[str], subcommands: dict[str, tuple[str, str, str]], width: int | None = None) -> str:
    """The whole help text for `peglab --help [group=option ...]`."""
    root = conf_dir()
    width = width or min(max(shutil.get_terminal_size((120, 24)).columns, 80), 140)
    config_text = (root / "config.yaml").read_text()
    config_yaml = yaml.safe_load(config_text)
    config = parse(config_text)
    groups = options(root)
    defaults = group_choices(config_yaml.get("defaults", []))
    choices = chosen(argv, defaults, groups)
    out = [config_yaml["hydra"]["help"]["header"].rstrip(), "",
           "usage: peglab [group=option ...] [key=value ...] [-m]    one cell; -m: a sweep over comma lists",
           "       peglab SUBCOMMAND ...                             (below; each has its own --help)",
           "       peglab --help [group=option ...]                  this text, for those options",
           "", "== Config groups: group=option (conf/<group>/<option>.yaml) =="]
    order = [g for g in defaults if g in groups] + [g for g in groups if g not in defaults]
    for group in order:
        opts = groups[group]
        default = defaults.get(group) or "none"
        now = choices.get(group) or "none"
        tag = f"default: {default}" + (f", shown: {now}" if now != default else "")
        out.append(f"{group}: {', '.join(opts)}  ({tag})")
        out += _rows([(name, opt.summary) for name, opt in opts.items()], width, indent="    ")
        if now != "none" and opts[now].sweeps:
            params = " ".join(f"{k}={v}" for k, v in opts[now].sweeps.items())
            out += textwrap.wrap(f"{group}={now} with -m sweeps {params} (a plain key=... on the command line "
                                 "replaces one)", width, initial_indent="    ", subsequent_indent="      ",
                                 break_on_hyphens=False, break_long_words=False)
    out += ["", "== Keys: key=default  comment (override any: key=value; lists: 'key=[1,2]') =="]
    sections = keys(choices, config, groups)
    longest = max(len(f"{e.key}={e.value}") for entries in sections.values() for e in entries)
    col = min(longest, 34) + 4
    for section, entries in sections.items():
        if section:
            head = next((e for e in entries if e.key == section), None)
            source = (f"{section}={choices[section]}: conf/{section}/{choices[section]}.yaml"
                      if choices.get(section) else "conf/config.yaml")
            out += ["", f"{section}.*  ({source})" + (f"  {head.comment}" if head and head.comment else "")]
            entries = [e for e in entries if e.key != section]
        rows = [(f"{e.key}.*" if e.value is None else f"{e.key}={e.value}", e.comment) for e in entries]
        out += _rows(rows, width, col=col)
    out += ["", "== Subcommands: peglab SUBCOMMAND --help for each =="]
    out += _rows([(name, text) for name, (_, _, text) in subcommands.items()], width)
    out += ["", "== Examples =="]
    out += _rows(list(EXAMPLES), width)
    footer = config_yaml["hydra"]["help"].get("footer")
    if footer:
        out += ["", footer.rstrip()]
    return "\n".join(out) + "\n"
