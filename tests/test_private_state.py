"""Each room keeps its own state: no module reads or writes another's private attributes.

Every module of ``server/helpcue``, ``export/helpcue_export`` and ``clients/python`` (the
generated protobuf code left out) is read with :mod:`ast`. A name that starts with one
underscore (dunders such as ``__class__`` are the language's, not private) may be reached
only on something the module owns:

- ``self``, ``cls`` and ``super()``;
- a class or function the module defines, or a call of such a class
  (``AudioStage(options)._recognizer()`` in the module that defines ``AudioStage``);
- inside a function, a name bound to an instance the module's own class made
  (``s = cls(params)``, ``g = Classifier(...)``) or a parameter annotated with the module's
  own class (``other: Window``, not a ``Protocol`` the module declares: its instances are
  other classes' objects): a class's own code may set the state of a new instance it
  restores from a snapshot, or read another instance of itself.

Anything else is a reach into another room: ``x._name`` read or written, ``getattr(x,
"_name")`` and its siblings with a literal name, and ``from module import _name``. The
documented exceptions are listed below, each with its reason; a site exception that no
longer matches anything fails too, so the list cannot grow stale. The checker is tested on
snippets that must and must not be flagged, so the tree's test cannot pass by checking
nothing.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("server/helpcue", "export/helpcue_export", "clients/python")
GENERATED = ("server/helpcue/proto/", "clients/python/helpcue_client/proto/")

#: Public APIs that happen to be spelled with a leading underscore, on any object.
PUBLIC_UNDERSCORE_NAMES = {
    "_replace": "namedtuple's documented API (the underscore keeps it apart from field names)",
    "_asdict": "namedtuple's documented API",
    "_fields": "namedtuple's documented API",
    "_make": "namedtuple's documented API",
    "_field_defaults": "namedtuple's documented API",
}

#: Public APIs of a named module that are spelled with a leading underscore.
PUBLIC_UNDERSCORE_OF_MODULE = {
    ("sys", "_getframe"): "documented in the sys module (CPython's frame access)",
    ("os", "_exit"): "documented in the os module (exit without cleanup, in a forked child)",
}

#: Sites (file, the expression as ast.unparse writes it) allowed to reach a private name.
SITE_EXCEPTIONS = {
    ("export/helpcue_export/fusion_models.py", "getattr(add, '_helpcue_int_missing', False)"):
        "reads back the marker this module sets on its own wrapper of skl2onnx's add_node, so the "
        "patch is applied once (the object is skl2onnx's attribute, the name is ours)",
}

_ATTR_FUNCS = {"getattr", "setattr", "hasattr", "delattr"}


@dataclass(frozen=True)
class Reach:
    """One place where a module reaches a private name it does not own."""

    path: str
    line: int
    code: str

    def __str__(self) -> str:
        return f"{self.path}:{self.line}: {self.code}"


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _annotation_names(node: ast.expr | None) -> set[str]:
    """Class names an annotation mentions (``Foo``, ``Foo | None``, ``"Foo"``, ``list[Foo]``)."""
    if node is None:
        return set()
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        try:
            node = ast.parse(node.value, mode="eval").body
        except SyntaxError:
            return set()
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name)}


class _Checker(ast.NodeVisitor):
    def __init__(self, path: str, tree: ast.Module) -> None:
        self.path = path
        self.reaches: list[Reach] = []
        defs = [n for n in ast.walk(tree) if isinstance(n, ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)]
        # a Protocol's instances are other classes' objects: its name owns nothing
        self.classes = {n.name for n in defs if isinstance(n, ast.ClassDef)
                        and not any(ast.unparse(b).endswith("Protocol") for b in n.bases)}
        self.own = {n.name for n in defs}
        self.scopes: list[set[str]] = []  # per enclosing function: names bound to the module's own instances

    # -- what the module owns

    def _makes_own(self, value: ast.expr) -> bool:
        """Whether ``value`` makes an instance of the module's own class (``cls(...)``, ``C(...)``,
        ``C.__new__(C)``)."""
        if not isinstance(value, ast.Call):
            return False
        f = value.func
        if isinstance(f, ast.Attribute) and f.attr == "__new__":
            f = f.value
        return isinstance(f, ast.Name) and (f.id == "cls" or f.id in self.classes)

    def _is_own(self, value: ast.expr) -> bool:
        if isinstance(value, ast.Name):
            return (value.id in ("self", "cls") or value.id in self.own
                    or any(value.id in scope for scope in self.scopes))
        if isinstance(value, ast.Call):
            f = value.func
            return (isinstance(f, ast.Name) and f.id == "super") or self._makes_own(value)
        return False

    def _flag(self, node: ast.AST) -> None:
        code = ast.unparse(node)
        if (self.path, code) not in SITE_EXCEPTIONS:
            self.reaches.append(Reach(self.path, getattr(node, "lineno", 0), code))

    # -- scopes

    def visit_FunctionDef(self, node: ast.FunctionDef | ast.AsyncFunctionDef) -> None:
        scope: set[str] = set()
        a = node.args
        for arg in (*a.posonlyargs, *a.args, *a.kwonlyargs):
            if _annotation_names(arg.annotation) & self.classes:
                scope.add(arg.arg)
        for n in ast.walk(node):
            if isinstance(n, ast.Assign) and self._makes_own(n.value):
                scope.update(t.id for t in n.targets if isinstance(t, ast.Name))
            elif isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name) and (
                    (n.value is not None and self._makes_own(n.value))
                    or _annotation_names(n.annotation) & self.classes):
                scope.add(n.target.id)
        self.scopes.append(scope)
        self.generic_visit(node)
        self.scopes.pop()

    def visit_AsyncFunctionDef(self, node: ast.AsyncFunctionDef) -> None:
        self.visit_FunctionDef(node)

    # -- the reaches

    def visit_Attribute(self, node: ast.Attribute) -> None:
        name = node.attr
        if _private(name) and name not in PUBLIC_UNDERSCORE_NAMES and not self._is_own(node.value):
            base = node.value
            if not (isinstance(base, ast.Name) and (base.id, name) in PUBLIC_UNDERSCORE_OF_MODULE):
                self._flag(node)
        self.generic_visit(node)

    def visit_Call(self, node: ast.Call) -> None:
        f = node.func
        if (isinstance(f, ast.Name) and f.id in _ATTR_FUNCS and len(node.args) >= 2
                and isinstance(node.args[1], ast.Constant) and isinstance(node.args[1].value, str)
                and _private(node.args[1].value) and not self._is_own(node.args[0])):
            self._flag(node)
        self.generic_visit(node)

    def visit_ImportFrom(self, node: ast.ImportFrom) -> None:
        if any(_private(a.name) for a in node.names):
            self._flag(node)


def private_reaches(source: str, path: str = "<snippet>") -> list[Reach]:
    """Every reach into another's private names in ``source`` (a module's text)."""
    tree = ast.parse(source, filename=path)
    checker = _Checker(path, tree)
    checker.visit(tree)
    return checker.reaches


def _modules() -> list[Path]:
    files = []
    for root in ROOTS:
        for p in sorted((REPO / root).rglob("*.py")):
            rel = p.relative_to(REPO).as_posix()
            if not rel.startswith(GENERATED) and "/." not in rel and "egg-info" not in rel:
                files.append(p)
    return files


def test_no_module_reaches_into_another_modules_private_state() -> None:
    files = _modules()
    for root in ROOTS:  # not vacuous: every root is read
        assert sum(1 for p in files if p.relative_to(REPO).as_posix().startswith(root)) >= 3, root
    reaches = [r for p in files for r in private_reaches(p.read_text(encoding="utf-8"), p.relative_to(REPO).as_posix())]
    assert not reaches, "private names reached from outside their room:\n" + "\n".join(map(str, reaches))


def test_every_site_exception_still_matches_a_site() -> None:
    for path, code in SITE_EXCEPTIONS:
        source = (REPO / path).read_text(encoding="utf-8")
        tree = ast.parse(source)
        assert any(ast.unparse(n) == code for n in ast.walk(tree)), f"stale exception: {path}: {code}"


BAD = [
    ("live._batcher = batcher", "live._batcher"),
    ("def f(live):\n    live._ops_room.set()", "live._ops_room"),
    ("def f(registry):\n    return registry.models._set_default('x')", "registry.models._set_default"),
    ("class Own:\n    def f(self):\n        with self.peers._lock:\n            pass", "self.peers._lock"),
    ("import helpcue.session as s\ns._MAX = 1", "s._MAX"),
    ("from helpcue.session import _gaze_rows", "from helpcue.session import _gaze_rows"),
    ("def f(o):\n    return getattr(o, '_secret')", "getattr(o, '_secret')"),
    ("def f(o):\n    setattr(o, '_secret', 1)", "setattr(o, '_secret', 1)"),
    ("import sys\nsys._current_frames()", "sys._current_frames"),
    ("class Own:\n    pass\ndef f(other: Foreign):\n    return other._x", "other._x"),
    ("class B(Protocol):\n    def _node(self): ...\ndef f(b: B):\n    return b._node()", "b._node"),
]

GOOD = [
    "class A:\n    def f(self):\n        self._x = 1\n        return self._x",
    "class A:\n    @classmethod\n    def f(cls):\n        a = cls()\n        a._x = 1\n        return cls._y",
    "class A:\n    def f(self):\n        return super()._g()",
    "class A:\n    _n = 1\ndef f():\n    return A._n",
    "class A:\n    def _g(self):\n        pass\ndef f():\n    A()._g()",
    "class A:\n    def merge(self, other: A | None):\n        return other._x",
    "class A:\n    def merge(self, other: 'A'):\n        return other._x",
    "def f():\n    g = A.__new__(A)\n    g._x = 1\nclass A:\n    pass",
    "def f(p):\n    return p._replace(a=1), p._asdict()",
    "import sys\nsys._getframe(1)",
    "def f(o):\n    return o.__class__, getattr(o, '__name__', None)",
    "def f():\n    def g():\n        pass\n    g._marker = True",
]


@pytest.mark.parametrize(("source", "flagged"), BAD)
def test_the_checker_flags_a_reach_into_another_room(source: str, flagged: str) -> None:
    assert [r.code for r in private_reaches(source)] == [flagged]


@pytest.mark.parametrize("source", GOOD)
def test_the_checker_lets_a_room_use_its_own_state(source: str) -> None:
    assert private_reaches(source) == []
