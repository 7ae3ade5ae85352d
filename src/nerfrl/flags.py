"""Command-line options generated from a stage's Config dataclass: every field is a flag, its
comment in the dataclass is the help, its type is the parser. The CLI, TOML tables and Config
then share one set of names and one set of docs."""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import re
from collections.abc import Callable
from typing import Annotated, Any, get_args, get_origin, get_type_hints

import typer

FIELD_DOC = re.compile(r"^\s+(\w+): [^=]+= .*?#\s*(.+)$")
CONTINUATION = re.compile(r"^\s+#\s*(.+)$")


def field_docs(config: type) -> dict[str, str]:
    """Each field's doc: the trailing comment of `name: type = default  # doc` with the comment
    lines right below it (its continuation), or the string right below the field (an attribute
    docstring), first sentence only; in the class or the dataclass it inherits the field from."""
    bases = [c for c in reversed(config.__mro__) if dataclasses.is_dataclass(c)]
    return {k: v for c in bases for k, v in _own_docs(c).items()}


def _own_docs(config: type) -> dict[str, str]:
    source = inspect.getsource(config)
    docs: dict[str, str] = {}
    last = None  # the field whose comment a comment-only line continues
    for line in source.splitlines():
        if m := FIELD_DOC.match(line):
            last = m.group(1)
            docs[last] = m.group(2).strip()
        elif last and (c := CONTINUATION.match(line)):
            docs[last] += " " + c.group(1).strip()
        else:
            last = None
    body = ast.parse(inspect.cleandoc("\n" + source)).body[0]
    assert isinstance(body, ast.ClassDef)
    for field, after in zip(body.body, body.body[1:], strict=False):
        if (
            isinstance(field, ast.AnnAssign)
            and isinstance(field.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            text = " ".join(after.value.value.split())
            docs.setdefault(field.target.id, text.split(". ")[0].rstrip("."))
    return docs


def _option_type(tp: Any) -> Any:
    """The type Typer parses for a Config field's type (tuples become repeated options)."""
    if get_origin(tp) is tuple:
        return list[get_args(tp)[0]] | None  # type: ignore[index]
    return tp | None


def with_config_flags(config: type, skip: tuple[str, ...] = ()) -> Callable[..., Any]:
    """Decorate a command `fn(..., **overrides)`: every Config field not in `skip` and not
    already a parameter of fn becomes `--field-name` (default: not given -> None), handed to fn
    in `overrides` (lists as tuples)."""

    def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
        sig = inspect.signature(fn)
        own = [p for p in sig.parameters.values() if p.kind is not p.VAR_KEYWORD]
        taken = {p.name for p in own} | set(skip)
        docs = field_docs(config)
        hints = get_type_hints(config)
        extra = []
        for f in dataclasses.fields(config):
            if f.name in taken:
                continue
            tp = _option_type(hints[f.name])
            help_ = f"{docs.get(f.name, f.name)} (config default: {f.default}; presets may set it)"
            option = typer.Option(help=help_, show_default=False)
            extra.append(
                inspect.Parameter(
                    f.name,
                    inspect.Parameter.KEYWORD_ONLY,
                    default=None,
                    annotation=Annotated[tp, option],
                )
            )
        names = {p.name for p in extra}

        @functools.wraps(fn)
        def command(**kwargs: Any) -> Any:
            overrides = {
                k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items() if k in names
            }
            return fn(**{k: v for k, v in kwargs.items() if k not in names}, **overrides)

        hint_of = get_type_hints(fn, include_extras=True)
        params = [p.replace(annotation=hint_of.get(p.name, p.annotation)) for p in own]
        kw_first = [
            p.replace(kind=p.KEYWORD_ONLY)
            if p.kind is p.POSITIONAL_OR_KEYWORD and p.default is not p.empty
            else p
            for p in params
        ]
        command.__signature__ = sig.replace(parameters=[*kw_first, *extra])  # type: ignore[attr-defined]
        command.__annotations__ = {p.name: p.annotation for p in [*kw_first, *extra]}
        del command.__wrapped__
        return command

    return wrap
