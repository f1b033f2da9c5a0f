"""Griffe extension: Sphinx roles in docstrings become code, linked where the target is known.

The docstrings write cross-references the Sphinx way (``:func:`forward_backward```,
``:class:`~models.protocol.PolicyModel```). Each becomes an optional cross-reference of
mkdocs-autorefs to the name resolved in the docstring's scope: a link when the API reference
documents it, plain code otherwise (never a broken link).
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|attr|mod|data|obj|exc|const):`(~?)([\w.]+)(\(\))?`")


def identifier(obj: griffe.Object, name: str) -> str:
    """The full path of ``name`` as written in ``obj``'s docstring (best effort)."""
    head, _, rest = name.partition(".")
    scope = obj if obj.is_module or obj.is_class else obj.parent
    while scope is not None:
        if head in scope.members:
            path = scope.members[head].path
            return f"{path}.{rest}" if rest else path
        if head == scope.name and scope.is_module:
            return f"{scope.path}.{rest}" if rest else scope.path
        scope = scope.parent
    return name


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring of a loaded package."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        self._visit(pkg)

    def _visit(self, obj: griffe.Object) -> None:
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(lambda m: self._link(obj, m), obj.docstring.value)
        for member in obj.members.values():
            if not member.is_alias and member.parent is obj:
                self._visit(member)

    @staticmethod
    def _link(obj: griffe.Object, match: re.Match) -> str:
        short, name, call = match.groups()
        shown = (name.rsplit(".", 1)[-1] if short else name) + (call or "")
        return (f'<autoref identifier="{identifier(obj, name)}" optional>'
                f"<code>{shown}</code></autoref>")
