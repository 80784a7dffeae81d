"""`ufo plugins`: every plugin distribution, its version, and what it registers."""

from __future__ import annotations

from rich.markup import escape
from rich.tree import Tree

from ufo_core.cli.common import console


def plugins() -> None:
    """List plugin distributions with their versions and what each registers; broken plugins show their error."""
    from ufo_core.registry import get_registry

    registry = get_registry()
    tree = Tree("[bold]ufo plugins[/] (entry-point group 'ufo')")
    for record in registry.plugins:
        status = "" if record.ok else " [bold red]BROKEN[/]"
        # every text a plugin controls is escaped: an error such as "[/usr/lib/x.so]" is not rich markup
        node = tree.add(f"[bold]{escape(record.distribution)}[/] {escape(record.version)}  "
                        f"[dim]{escape(record.name)} = {escape(record.module)}[/]{status}")
        for kind, names in record.registered.items():
            node.add(escape(f"{kind.replace('_', ' ')}: {', '.join(names)}"))
        if record.ok and not record.registered:
            node.add("[dim](registers nothing)[/]")
        for error in record.errors:
            node.add(f"[red]{escape(error.strip())}[/]")
    console.print(tree)
