"""A griffe extension for the API reference: the docstrings' Sphinx roles (``:class:`~a.B```, ``:meth:`B.c```,
``:func:``, ``:mod:``, ``:data:``, ``:attr:``, ``:exc:``, ``:obj:``, with an explicit ``title <target>``) become
mkdocs-autorefs cross-references, linked where the target is documented and plain code elsewhere, so no raw
role reaches the site. A name without its module (``:class:`FPOTrainer```) is looked up in the docstring's own
module first."""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|meth|func|mod|data|attr|exc|obj):`(~?)([^`<]+?)(?:\s*<([^>`]+)>)?`")


def convert(text: str, module: griffe.Object | None = None) -> str:
    """``text`` with every Sphinx role replaced by an optional autorefs cross-reference; ``module``: where a name
    given without its module is looked up first."""

    def reference(match: re.Match) -> str:
        tilde, text, target = match.groups()
        if target:
            title, identifier = text.strip(), target.strip()
        else:
            identifier = text.strip()
            title = identifier.rsplit(".", 1)[-1] if tilde else identifier
        identifier = identifier.removesuffix("()")
        head = identifier.split(".", 1)[0]
        if module is not None and head in module.members:
            member = module.members[head]
            if member.is_alias:  # imported into the module: its own path
                try:
                    identifier = member.target_path + identifier[len(head) :]
                except Exception:  # noqa: BLE001 - an unresolvable import: leave the name as it is
                    pass
            else:
                identifier = f"{module.path}.{identifier}"
        return f'<autoref identifier="{identifier}" optional><code>{title}</code></autoref>'

    return _ROLE.sub(reference, text)


def _walk(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if not member.is_alias:
            yield from _walk(member)


class SphinxRoles(griffe.Extension):
    """Rewrites the roles of every docstring of a package once it is loaded whole."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        for obj in _walk(pkg):
            if obj.docstring is not None:
                obj.docstring.value = convert(obj.docstring.value, obj.module)
