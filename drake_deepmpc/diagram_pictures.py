"""Pictures of a Drake diagram drawn by Graphviz's ``dot``: SVG text for a
notebook (block titles without module paths, optionally only some output
ports) and a rendered file."""

import re
import shutil
import subprocess
from pathlib import Path


def diagram_svg(diagram, max_depth=1, outputs=None):
    """``diagram.GetGraphvizString(max_depth)`` drawn by Graphviz as SVG
    text, each block titled by its class name without the module path and,
    given ``outputs``, with only those of the diagram's output ports (a
    controller's ``control``, say, not its diagnostics): a picture that
    reads at page width. ``max_depth`` 0 draws the diagram as one block with
    its ports, 1 its blocks.

    Args:
        diagram: A Drake `Diagram`.
        max_depth: The depth of subsystems drawn.
        outputs: The names of the output ports to draw, or None for all.

    Returns:
        The SVG text, or None (with a message on stdout) when ``dot`` is not
        installed.
    """
    dot = shutil.which("dot")
    if dot is None:
        print("Graphviz 'dot' is not installed; skipped the diagram picture")
        return None
    text = _dot_text(diagram, max_depth, outputs)
    return subprocess.run(
        [dot, "-Tsvg"], input=text.encode(), capture_output=True, check=True
    ).stdout.decode()


def _dot_text(diagram, max_depth, outputs):
    """The Graphviz text :func:`diagram_svg` draws."""
    if max_depth == 0 and outputs is not None:
        text = _block(diagram, outputs)
    else:
        text = diagram.GetGraphvizString(max_depth=max_depth)
        if outputs is not None:
            text = _only_outputs(diagram, text, outputs)
    text = re.sub(r"<B>[\w.]+\.(\w+)</B>", r"<B>\1</B>", text)
    return text


def _block(diagram, outputs):
    """The Graphviz text of ``diagram`` as one block: its input ports, and
    those of its output ports in ``outputs``."""
    inputs = [
        diagram.get_input_port(i).get_name() for i in range(diagram.num_input_ports())
    ]
    shown = [
        diagram.get_output_port(i).get_name()
        for i in range(diagram.num_output_ports())
        if diagram.get_output_port(i).get_name() in outputs
    ]
    rows = []
    for k in range(max(len(inputs), len(shown))):
        cells = [names[k] if k < len(names) else "" for names in (inputs, shown)]
        rows.append(
            "<TR>" + "".join(f'<TD BORDER="1">{c}</TD>' for c in cells) + "</TR>"
        )
    title = f"<B>{type(diagram).__name__}</B>"
    if diagram.get_name():
        title += f"<BR/>name={diagram.get_name()}"
    return (
        "digraph block {\nrankdir=LR\nblock [shape=none, label=<"
        '<TABLE BORDER="0" CELLSPACING="0">'
        f'<TR><TD BORDER="1" COLSPAN="2">{title}</TD></TR>'
        + "".join(rows)
        + "</TABLE>>];\n}"
    )


def _only_outputs(diagram, text, outputs):
    """The Graphviz text without the diagram's output ports not in
    ``outputs``: their rows in the output-port table (``s<id>out``, the
    first such table in Drake's text) and the edges into them."""
    dropped = {
        str(i)
        for i in range(diagram.num_output_ports())
        if diagram.get_output_port(i).get_name() not in outputs
    }
    table = re.search(r"(s(\d+)out) \[shape=none, label=<(.*?)>\];", text, re.S)
    name = table.group(1)
    rows = [
        line
        for line in table.group(3).splitlines()
        if re.search(r'PORT="(\d+)"', line) is None
        or re.search(r'PORT="(\d+)"', line).group(1) not in dropped
    ]
    text = text[: table.start(3)] + "\n".join(rows) + text[table.end(3) :]
    edges = re.compile(rf"^.*-> {name}:(\d+):.*$")
    return "\n".join(
        line
        for line in text.splitlines()
        if not (edges.match(line) and edges.match(line).group(1) in dropped)
    )


def render_diagram(diagram, path, max_depth=1):
    """Renders ``diagram.GetGraphvizString()`` with Graphviz's ``dot`` into
    ``path`` (the format from its suffix, e.g. .svg or .png).

    Args:
        diagram: A Drake `Diagram`.
        path: The picture's file.
        max_depth: The depth of subsystems drawn.

    Returns:
        The path written, or None (with a message on stdout) when ``dot`` is
        not installed.
    """
    dot = shutil.which("dot")
    if dot is None:
        print("Graphviz 'dot' is not installed; skipped the diagram picture")
        return None
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run(
        [dot, f"-T{path.suffix.lstrip('.')}", "-o", str(path)],
        input=diagram.GetGraphvizString(max_depth=max_depth).encode(),
        check=True,
    )
    return path
