"""Command-line help from module docstrings, as plain text.

Docstrings are written in reStructuredText (````code````, ```name```, ``:func:`x```); ``--help``
shows them without that markup. A command's description is the first paragraph of its module
docstring (a sentence or two); the rest of the docstring becomes the epilog, printed after the
options with its own line breaks, so usage blocks and lists keep their shape.
"""

from __future__ import annotations

import argparse
import re
import textwrap

_ROLE = re.compile(r":[a-z]+:`([^`]*)`")
_DOUBLE = re.compile(r"``(.+?)``", re.S)
_SINGLE = re.compile(r"`([^`\n]+)`(?:_)?")
_BULLET = re.compile(r"^(\s*(?:[-*]|\d+\.)\s+)")


def plain(text: str | None) -> str:
    """``text`` without reStructuredText inline markup (roles, literals, interpreted text)."""
    if not text:
        return text or ""
    text = _ROLE.sub(r"\1", text)
    text = _DOUBLE.sub(r"\1", text)
    text = _SINGLE.sub(r"\1", text)
    return re.sub(r"(\S)::$", r"\1:", text, flags=re.M)  # reST's literal-block marker


def paragraphs(doc: str | None) -> list[str]:
    doc = textwrap.dedent((doc or "").strip("\n"))
    return [p.strip("\n") for p in re.split(r"\n\s*\n", doc) if p.strip()]


def _strip_command_prefix(first: str) -> str:
    """'scenepolicy eval: walk seeded ...' -> 'Walk seeded ...' (the usage line names the command)."""
    m = re.match(r"^scenepolicy [^:]*?:\s+(.*)$", first, re.S)
    if m and m.group(1):
        rest = m.group(1)
        return rest[0].upper() + rest[1:]
    return first


def description(doc: str | None) -> str:
    """The docstring's first paragraph, plain, on one line."""
    ps = paragraphs(doc)
    if not ps:
        return ""
    return _strip_command_prefix(" ".join(plain(ps[0]).split()))


def epilog(doc: str | None) -> str | None:
    """Everything after the first paragraph, plain, line breaks kept."""
    ps = paragraphs(doc)
    return "\n\n".join(plain(p) for p in ps[1:]) or None


def summary(doc: str | None) -> str:
    """The first sentence of the docstring (a one-line help for a list of commands)."""
    d = description(doc)
    m = re.match(r"^(.+?[.!?])(\s|$)", d)
    return m.group(1) if m else d


class PlainFormatter(argparse.HelpFormatter):
    """Help without reST markup. Description and epilog: prose paragraphs and list items are
    re-wrapped to the terminal, indented (code) blocks are kept as written."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        width = max(30, width - len(indent))
        blocks = []
        for para in re.split(r"\n\s*\n", plain(text).strip("\n")):
            lines = para.splitlines()
            if all(ln.startswith((" ", "\t")) for ln in lines if ln.strip()):  # a code block: as written
                blocks.append("\n".join(indent + ln.rstrip() for ln in lines))
                continue
            items: list[list[str]] = []
            for ln in lines:
                if _BULLET.match(ln) or not items:
                    items.append([ln])
                else:
                    items[-1].append(ln)
            out = []
            for item in items:
                m = _BULLET.match(item[0])
                hang = " " * len(m.group(1)) if m else ""
                out += textwrap.wrap(" ".join(x.strip() for x in item), width=width, initial_indent=indent,
                                     subsequent_indent=indent + hang, break_on_hyphens=False, break_long_words=False)
            blocks.append("\n".join(out))
        return "\n\n".join(blocks)

    def _expand_help(self, action: argparse.Action) -> str:
        return plain(super()._expand_help(action))


def _formatter_for(cls: type) -> type:
    if issubclass(cls, PlainFormatter):
        return cls
    if cls in (argparse.HelpFormatter, argparse.RawDescriptionHelpFormatter, argparse.RawTextHelpFormatter):
        return PlainFormatter
    return type(f"Plain{cls.__name__}", (PlainFormatter, cls), {})


def make_plain(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give ``parser`` and every sub-parser under it the plain formatter, and plain text for
    their descriptions, epilogs and option help."""
    seen: set[int] = set()

    def visit(p: argparse.ArgumentParser) -> None:
        if id(p) in seen:
            return
        seen.add(id(p))
        p.formatter_class = _formatter_for(p.formatter_class)
        p.description = plain(p.description) if p.description else p.description
        p.epilog = plain(p.epilog) if p.epilog else p.epilog
        for a in p._actions:
            if isinstance(a.help, str):
                a.help = plain(a.help)
            if isinstance(a, argparse._SubParsersAction):
                for choice in a._choices_actions:
                    if isinstance(choice.help, str):
                        choice.help = plain(choice.help)
                for sp in a.choices.values():
                    visit(sp)

    visit(parser)
    return parser
