"""The API reference: every public name documented, the site built with
Sphinx (warnings as errors, as ``make docs``) and a page rendered by headless
Chromium."""

import dataclasses
import importlib
import inspect
import json
import pkgutil
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from pydrake.systems.framework import Diagram, LeafSystem

import drake_deepmpc
from drake_deepmpc import checkpoint, closed_loop, controllers, models
from drake_deepmpc.learning import disturbance_bounds
from tests.fixtures import headless_chromium

ROOT = Path(__file__).resolve().parents[1]

#: Base classes that declare no ports of their own.
PORTLESS_BASES = {"drake_deepmpc.systems.sampled_system.SampledSystem"}


def _modules():
    names = [drake_deepmpc.__name__]
    for info in pkgutil.walk_packages(drake_deepmpc.__path__, "drake_deepmpc."):
        if not info.name.endswith("__main__"):  # the CLI: its --help documents it
            names.append(info.name)
    return [importlib.import_module(name) for name in names]


def _public(module):
    """The public classes and functions ``module`` defines."""
    for name, value in vars(module).items():
        if name.startswith("_") or getattr(value, "__module__", None) != (
            module.__name__
        ):
            continue
        if inspect.isclass(value) or inspect.isfunction(value):
            yield f"{module.__name__}.{name}", value


def _methods(cls):
    for name, value in vars(cls).items():
        if not name.startswith("_") and inspect.isfunction(value):
            yield name, value


def test_every_module_is_in_the_api_reference():
    pages = "".join(p.read_text() for p in (ROOT / "docs/api").glob("*.rst"))
    listed = set(re.findall(r"^\.\. automodule:: (\S+)$", pages, re.M))
    assert {m.__name__ for m in _modules()} - listed == set()


def test_every_public_module_class_function_and_method_has_a_docstring():
    undocumented = []
    for module in _modules():
        if not inspect.getdoc(module):
            undocumented.append(module.__name__)
        for qualified, value in _public(module):
            members = [(qualified, value)]
            if inspect.isclass(value):
                members += [(f"{qualified}.{n}", m) for n, m in _methods(value)]
            for name, member in members:
                # getdoc: an override keeps the docstring of what it overrides.
                doc = inspect.getdoc(getattr(value, name.rsplit(".")[-1], member))
                if not (doc or "").strip():
                    undocumented.append(name)
    assert undocumented == []


def test_every_system_draws_its_ports_and_documents_its_arguments():
    missing = []
    for module in _modules():
        for name, value in _public(module):
            if not (inspect.isclass(value) and issubclass(value, LeafSystem | Diagram)):
                continue
            if name in PORTLESS_BASES:
                continue
            doc = inspect.getdoc(value)
            if ".. pydrake_system::" not in doc:
                missing.append(f"{name}: no port diagram")
            missing += _undocumented_arguments(name, value, doc)
    assert missing == []


def _undocumented_arguments(name, function, doc, variadic=True):
    """The parameters of ``function`` that its docstring's Args do not name
    (with ``variadic`` false, *args and **kwargs need not be named)."""
    parameters = [
        parameter
        for parameter, p in inspect.signature(function).parameters.items()
        if parameter not in ("self", "cls")
        and (variadic or p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD))
    ]
    args = doc.split("Args:", 1)[1] if "Args:" in doc else ""
    args = re.split(r"^\S", args, maxsplit=1, flags=re.M)[0]  # up to Returns:
    # An entry names one argument or several: "model, config: As for ...".
    entries = re.findall(r"^ {4}(\**\w+(?:, \w+)*)(?: \(.*\))?:", args, re.M)
    named = {n.lstrip("*") for entry in entries for n in entry.split(", ")}
    return [f"{name}: argument {p!r} undocumented" for p in parameters
            if p not in named]  # fmt: skip


def _constructor(cls):
    """The ``__init__`` the package defines for ``cls`` (its own or a base
    class's), or None: a dataclass's or NamedTuple's is generated from its
    fields, documented where they are declared, and an exception's or
    other class's is Python's or Drake's."""
    init = next((c.__dict__["__init__"] for c in cls.__mro__ if "__init__" in
                 c.__dict__), None)  # fmt: skip
    generated = dataclasses.is_dataclass(cls) or hasattr(cls, "_fields")
    ours = getattr(init, "__module__", "").startswith(drake_deepmpc.__name__)
    return init if ours and not generated else None


def _callables(module):
    """(name, callable, docstring) of each public function, method (static
    and class methods too) and constructor ``module`` defines; a method
    without a docstring of its own has the one it overrides."""
    for qualified, value in _public(module):
        if not inspect.isclass(value):
            yield qualified, value, inspect.getdoc(value)
            continue
        if _constructor(value) is not None:
            yield qualified, value, inspect.getdoc(value)
        for name, member in vars(value).items():
            if isinstance(member, staticmethod | classmethod):
                member = member.__func__
            if not name.startswith("_") and inspect.isfunction(member):
                method = getattr(value, name)
                yield f"{qualified}.{name}", method, inspect.getdoc(method)


def test_every_public_function_method_and_constructor_names_its_arguments():
    missing = []
    for module in _modules():
        for qualified, function, doc in _callables(module):
            missing += _undocumented_arguments(
                qualified, function, doc or "", variadic=False
            )
    assert missing == []


@pytest.mark.parametrize(
    "function",
    [
        *controllers.CONTROLLERS.values(),
        controllers.build_oracle_mpc_controller,
        checkpoint.network_state,
        checkpoint.save_network,
        checkpoint.load_network,
        checkpoint.set_network_state,
        disturbance_bounds.estimate_disturbance_bounds,
        closed_loop.build_closed_loop,
        models.ControlAffineModel,
        models.SystemModel,
        models.MultibodyPlantModel,
        models.SkidSteerRobot,
    ],
    ids=lambda f: f.__name__,
)
def test_the_entry_points_document_their_arguments_and_errors(function):
    doc = inspect.getdoc(function)
    assert _undocumented_arguments(function.__name__, function, doc) == []
    if "raise " in inspect.getsource(function) or function.__module__.endswith(
        "controllers"
    ):
        assert "Raises:" in doc


#: Read back by the test from the rendered page: what the browser laid out.
PROBE = """<script>
window.addEventListener("load", () => {
  const image = document.querySelector('img[src$="deep_mpc_controller.svg"]');
  const heading = document.querySelector("h1");
  const code = document.querySelector("div.highlight pre");
  const box = (e) => (e ? e.getBoundingClientRect().height : 0);
  const probe = document.createElement("pre");
  probe.id = "probe";
  probe.textContent = JSON.stringify({
    heading: heading ? heading.textContent : null,
    heading_height: box(heading),
    image_width: image ? image.naturalWidth : 0,
    image_height: box(image),
    code_font: code ? getComputedStyle(code).fontFamily : null,
    code_height: box(code),
  });
  document.body.appendChild(probe);
});
</script>"""


def test_the_site_builds_without_warnings_and_a_page_renders_in_chromium(tmp_path):
    chromium = shutil.which("chromium")
    if chromium is None:
        pytest.skip("Chromium is not installed (.ci/run installs Debian's chromium)")
    site = tmp_path / "site"
    # The command of `make docs`: -W, every warning an error.
    build = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q"]
        + ["-c", "docs", "-b", "html", ".", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stderr
    assert build.stderr == ""
    page = site / "README.html"
    page.write_text(page.read_text().replace("</body>", PROBE + "</body>"))
    dom = subprocess.run(
        [
            *headless_chromium(chromium, tmp_path / "chromium-profile"),
            "--virtual-time-budget=2000",
            "--dump-dom",
            page.as_uri(),
        ],
        check=True,
        capture_output=True,
        text=True,
        timeout=300,  # a hung browser fails the test instead of stalling CI
    ).stdout
    found = re.search(r'<pre id="probe">(.*?)</pre>', dom, re.S)
    assert found, dom[-2000:]
    probe = json.loads(found.group(1).replace("&quot;", '"'))
    assert probe["heading"].startswith("drake_deepmpc")
    assert probe["heading_height"] > 0
    # The controller diagram's SVG decoded and laid out.
    assert probe["image_width"] > 100 and probe["image_height"] > 100
    assert "mono" in probe["code_font"].lower() and probe["code_height"] > 0
    api = (site / "docs/api/systems.html").read_text()
    assert 'class="pydrake-system"' in api and "state_reference" in api
