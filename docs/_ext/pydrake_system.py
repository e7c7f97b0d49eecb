"""The ``.. pydrake_system::`` directive of Drake's docstrings: a system's
ports drawn as a block, inputs on the left, outputs on the right."""

import html

import yaml
from docutils import nodes
from docutils.parsers.rst import Directive


class PydrakeSystem(Directive):
    has_content = True

    def run(self):
        try:
            spec = yaml.safe_load("\n".join(self.content))
            name = spec["name"]
            inputs = spec.get("input_ports", [])
            outputs = spec.get("output_ports", [])
        except (yaml.YAMLError, KeyError, TypeError) as error:
            raise self.error(f"pydrake_system: {error}") from None
        rows = max(len(inputs), len(outputs), 1)
        cells = []
        for i in range(rows):
            left = f"{html.escape(inputs[i])} →" if i < len(inputs) else ""
            right = f"→ {html.escape(outputs[i])}" if i < len(outputs) else ""
            block = (
                f'<td class="system" rowspan="{rows}">{html.escape(name)}</td>'
                if i == 0
                else ""
            )
            cells.append(
                f'<tr><td class="input">{left}</td>{block}'
                f'<td class="output">{right}</td></tr>'
            )
        table = (
            '<table class="pydrake-system"><tbody>'
            + "".join(cells)
            + "</tbody></table>"
        )
        return [nodes.raw("", table, format="html")]


def setup(app):
    app.add_directive("pydrake_system", PydrakeSystem)
    app.add_css_file("pydrake_system.css")
    return {"parallel_read_safe": True, "parallel_write_safe": True}
