"""`ufo plugins`: every plugin distribution, its version, and what it registers."""

from __future__ import annotations

from rich.tree import Tree

from ufo_core.cli.common import console


def plugins() -> None:
    """List plugin distributions with their versions and what each registers; broken plugins show their error."""
    from ufo_core.registry import get_registry

    registry = get_registry()
    tree = Tree("[bold]ufo plugins[/] (entry-point group 'ufo')")
    for record in registry.plugins:
        status = "" if record.ok else " [bold red]BROKEN[/]"
        node = tree.add(f"[bold]{record.distribution}[/] {record.version}  [dim]{record.name} = {record.module}[/]"
                        f"{status}")
        for kind, names in record.registered.items():
            node.add(f"{kind.replace('_', ' ')}: {', '.join(names)}")
        if record.ok and not record.registered:
            node.add("[dim](registers nothing)[/]")
        for error in record.errors:
            node.add(f"[red]{error.strip()}[/]")
    console.print(tree)
