"""Docstring and type-hint coverage of solvers/, problems/ and bench/, checked with ``ast``.

What is counted (the public API an author reads):

- public top-level functions and classes of every module (names not starting with ``_``),
  and the public methods of public classes (nested public classes too); ``__init__`` and
  ``__call__`` count as public, other dunder methods do not; functions defined inside
  functions do not count; neither do ``@typing.overload`` stubs nor property setters/deleters;
- docstrings: every counted function, method and class, except ``__init__`` (the class
  docstring documents it);
- parameter annotations: every parameter of a counted function or method (including
  ``*args``/``**kwargs``), except the ``self``/``cls`` of methods;
- return annotations: every counted function and method; ``__init__`` needs ``-> None``.

Thresholds (the level of the anchors, qpsolvers and qpbenchmark): at least ``MIN_SHARE`` of
the names documented and of the parameters and returns annotated, over the three layers
together; and no module docstring over ``MAX_MODULE_DOC_LINES`` lines (a longer one belongs
in a design note under docs/, linked from a short docstring).

``python tests/test_docstrings.py`` prints the figures per layer and the worst files.
"""
from __future__ import annotations

import ast
import functools
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LAYERS = ("solvers", "problems", "bench")
MIN_SHARE = 0.90
MAX_MODULE_DOC_LINES = 100
#: how many files and names a failure message lists
WORST_FILES = 15
MAX_NAMES = 200

#: dunder methods that count as public
PUBLIC_DUNDERS = {"__init__", "__call__"}


@dataclass
class Coverage:
    """The counts for one file (or a sum of files), with the names that lack each item."""

    docs: int = 0
    documented: int = 0
    params: int = 0
    annotated: int = 0
    returns: int = 0
    returned: int = 0
    undocumented: list[str] = field(default_factory=list)
    unannotated: list[str] = field(default_factory=list)
    no_return: list[str] = field(default_factory=list)

    def __iadd__(self, other: Coverage) -> Coverage:
        """Add another file's counts and names to these."""
        self.docs += other.docs
        self.documented += other.documented
        self.params += other.params
        self.annotated += other.annotated
        self.returns += other.returns
        self.returned += other.returned
        self.undocumented += other.undocumented
        self.unannotated += other.unannotated
        self.no_return += other.no_return
        return self

    @property
    def missing(self) -> int:
        """All the missing items together (how a file ranks among the worst)."""
        return (self.docs - self.documented) + (self.params - self.annotated) + (self.returns - self.returned)

    def shares(self) -> tuple[float, float, float]:
        """(documented, parameters annotated, returns annotated), each as a share of 1."""
        return (_share(self.documented, self.docs), _share(self.annotated, self.params),
                _share(self.returned, self.returns))

    def line(self) -> str:
        """The three figures with their counts, on one line."""
        d, p, r = self.shares()
        return (f"docstrings {d:6.1%} ({self.documented}/{self.docs}), "
                f"parameters {p:6.1%} ({self.annotated}/{self.params}), "
                f"returns {r:6.1%} ({self.returned}/{self.returns})")


def _share(n: int, total: int) -> float:
    """``n / total``, 1 when there is nothing to count."""
    return n / total if total else 1.0


def _modules() -> list[Path]:
    """Every module file of the three layers."""
    return [p for layer in LAYERS for p in sorted((REPO / layer).rglob("*.py")) if "__pycache__" not in p.parts]


def _rel(path: Path) -> str:
    """The path from the repository root (if under it), with forward slashes."""
    return (path.relative_to(REPO) if path.is_relative_to(REPO) else path).as_posix()


def _body(nodes: list[ast.stmt]) -> list[ast.stmt]:
    """The statements of a module or class body, looking inside ``if``/``try``/``with`` blocks
    (``if TYPE_CHECKING:``, optional imports), but not inside functions or classes."""
    out: list[ast.stmt] = []
    for node in nodes:
        if isinstance(node, ast.If):
            out += _body(node.body) + _body(node.orelse)
        elif isinstance(node, ast.Try | ast.TryStar):
            out += _body(node.body) + _body(node.orelse) + _body(node.finalbody)
            for handler in node.handlers:
                out += _body(handler.body)
        elif isinstance(node, (ast.With, ast.AsyncWith)):
            out += _body(node.body)
        else:
            out.append(node)
    return out


def _decorator_names(node: ast.FunctionDef | ast.AsyncFunctionDef) -> list[str]:
    """The decorators as dotted names (``overload``, ``typing.overload``, ``x.setter``...)."""
    names = []
    for dec in node.decorator_list:
        target = dec.func if isinstance(dec, ast.Call) else dec
        parts = []
        while isinstance(target, ast.Attribute):
            parts.append(target.attr)
            target = target.value
        if isinstance(target, ast.Name):
            parts.append(target.id)
        names.append(".".join(reversed(parts)))
    return names


def _is_public(name: str) -> bool:
    """Whether a method counts: not private, or one of ``PUBLIC_DUNDERS``."""
    return not name.startswith("_") or name in PUBLIC_DUNDERS


def _function(node: ast.FunctionDef | ast.AsyncFunctionDef, where: str, prefix: str, cov: Coverage) -> None:
    """Count one public function, or method if ``prefix`` (its class's dotted name and a dot)."""
    method = bool(prefix)
    decorators = _decorator_names(node)
    if any(d.split(".")[-1] == "overload" for d in decorators):
        return
    if any(d.split(".")[-1] in ("setter", "deleter") for d in decorators):
        return
    name = f"{where}:{node.lineno} {prefix}{node.name}"
    if node.name != "__init__":
        cov.docs += 1
        if ast.get_docstring(node) is not None:
            cov.documented += 1
        else:
            cov.undocumented.append(name)
    args = node.args
    positional = args.posonlyargs + args.args
    if method and positional and "staticmethod" not in decorators and positional[0].arg in ("self", "cls"):
        positional = positional[1:]
    params = positional + args.kwonlyargs + [a for a in (args.vararg, args.kwarg) if a is not None]
    for arg in params:
        cov.params += 1
        if arg.annotation is not None:
            cov.annotated += 1
        else:
            cov.unannotated.append(f"{name}({arg.arg})")
    cov.returns += 1
    if node.returns is not None:
        cov.returned += 1
    else:
        cov.no_return.append(name)


def _class(node: ast.ClassDef, where: str, prefix: str, cov: Coverage) -> None:
    """Count one public class and its public methods (and nested public classes)."""
    cov.docs += 1
    if ast.get_docstring(node) is not None:
        cov.documented += 1
    else:
        cov.undocumented.append(f"{where}:{node.lineno} {prefix}{node.name}")
    inner = f"{prefix}{node.name}."
    for item in _body(node.body):
        if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)) and _is_public(item.name):
            _function(item, where, inner, cov)
        elif isinstance(item, ast.ClassDef) and not item.name.startswith("_"):
            _class(item, where, inner, cov)


def coverage(path: Path) -> Coverage:
    """The counts for one module file."""
    tree = ast.parse(path.read_text(), str(path))
    cov = Coverage()
    where = _rel(path)
    for node in _body(tree.body):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
            _function(node, where, "", cov)
        elif isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            _class(node, where, "", cov)
    return cov


def module_doc_lines(path: Path) -> int:
    """How many lines the module's docstring runs to (0 if it has none)."""
    doc = ast.get_docstring(ast.parse(path.read_text(), str(path)), clean=False)
    return len(doc.splitlines()) if doc else 0


@functools.cache
def figures() -> tuple[dict[str, Coverage], dict[str, Coverage], Coverage]:
    """(per file, per layer, total)."""
    files = {_rel(p): coverage(p) for p in _modules()}
    layers = {layer: Coverage() for layer in LAYERS}
    total = Coverage()
    for rel, cov in files.items():
        layers[rel.split("/")[0]] += cov
        total += cov
    return files, layers, total


def report(files: dict[str, Coverage], layers: dict[str, Coverage], total: Coverage) -> str:
    """The figures per layer and the worst files, as text."""
    lines = [f"{layer:9s} {cov.line()}" for layer, cov in layers.items()]
    lines.append(f"{'all':9s} {total.line()}")
    worst = sorted((c.missing, rel) for rel, c in files.items() if c.missing)[::-1][:WORST_FILES]
    if worst:
        lines.append("worst files (missing docstrings + parameter + return annotations):")
        lines += [f"  {n:4d}  {rel}: {files[rel].line()}" for n, rel in worst]
    return "\n".join(lines)


def _names(title: str, names: list[str]) -> str:
    """A titled list of names, cut at ``MAX_NAMES``."""
    shown = names[:MAX_NAMES]
    more = f"\n  ... and {len(names) - len(shown)} more" if len(names) > len(shown) else ""
    return f"{title} ({len(names)}):\n  " + "\n  ".join(shown) + more


def test_docstrings_cover_the_public_api() -> None:
    files, layers, total = figures()
    share = total.shares()[0]
    assert share >= MIN_SHARE, (
        f"{share:.1%} of the public functions, methods and classes have a docstring (at least "
        f"{MIN_SHARE:.0%} needed; add one to three lines: what it does and why)\n"
        + report(files, layers, total) + "\n" + _names("undocumented", total.undocumented))


def test_parameters_are_annotated() -> None:
    files, layers, total = figures()
    share = total.shares()[1]
    assert share >= MIN_SHARE, (
        f"{share:.1%} of the parameters of public functions and methods are annotated (at least "
        f"{MIN_SHARE:.0%} needed)\n"
        + report(files, layers, total) + "\n" + _names("parameters without annotation", total.unannotated))


def test_returns_are_annotated() -> None:
    files, layers, total = figures()
    share = total.shares()[2]
    assert share >= MIN_SHARE, (
        f"{share:.1%} of the public functions and methods have a return annotation (at least "
        f"{MIN_SHARE:.0%} needed; ``-> None`` on ``__init__`` too)\n"
        + report(files, layers, total) + "\n" + _names("without return annotation", total.no_return))


def test_module_docstrings_are_short() -> None:
    long = {_rel(p): n for p in _modules() if (n := module_doc_lines(p)) > MAX_MODULE_DOC_LINES}
    assert not long, (
        f"module docstrings over {MAX_MODULE_DOC_LINES} lines (move the design note to docs/<topic>.md "
        f"and leave a short docstring that says 'See docs/<topic>.md'):\n"
        + "\n".join(f"  {rel}: {n} lines" for rel, n in sorted(long.items(), key=lambda kv: -kv[1])))


def test_the_counting_sees_what_it_should(tmp_path: Path) -> None:
    """The rules on a small module: what counts, what is missing."""
    source = '''
import typing
class A:
    """Doc."""
    def __init__(self, x, y: int):
        pass
    def m(self, a: int) -> int:
        return a
    def _private(self, b):
        pass
    def __repr__(self):
        return ""
    @property
    def p(self) -> int:
        """Doc."""
        return 1
    @p.setter
    def p(self, v):
        pass
    @staticmethod
    def s(self_like):
        """Doc."""
def f(*args, **kwargs) -> None:
    """Doc."""
    def inner(z):
        pass
@typing.overload
def g(a: int) -> int: ...
def g(a):
    return a
class _Hidden:
    def m(self, q):
        pass
'''
    path = tmp_path / "mod.py"
    path.write_text(source)
    cov = coverage(path)
    # docs: A, m, p, s, f, g (not __init__, _private, __repr__, the setter, the overload, inner, _Hidden)
    assert (cov.docs, cov.documented) == (6, 4)
    # params: x, y, a, self_like, args, kwargs, a (g)
    assert (cov.params, cov.annotated) == (7, 2)
    # returns: __init__, m, p, s, f, g
    assert (cov.returns, cov.returned) == (6, 3)
    assert [n.split(" ")[1] for n in cov.undocumented] == ["A.m", "g"]
    assert [n.split(" ")[1] for n in cov.unannotated] == ["A.__init__(x)", "A.s(self_like)", "f(args)",
                                                          "f(kwargs)", "g(a)"]


def test_a_long_module_docstring_is_seen(tmp_path: Path) -> None:
    path = tmp_path / "mod.py"
    path.write_text('"""' + "line\n" * MAX_MODULE_DOC_LINES + 'last."""\nx = 1\n')
    assert module_doc_lines(path) == MAX_MODULE_DOC_LINES + 1
    path.write_text("x = 1\n")
    assert module_doc_lines(path) == 0


if __name__ == "__main__":
    print(report(*figures()))
