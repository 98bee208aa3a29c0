"""The syntax of Mitsuba 3's scene XML: elements with lines, `$name` parameters, includes, ids.

`read_document(path, parameters)` parses a scene file into a tree of `Element`s whose
attributes are final: each `<default name=".." value=".."/>` gives a parameter its value
unless `parameters` (Mitsuba's `-D name=value`) already does, and every `$name` in an
attribute after it is replaced by the value (an unknown name is an error);
`<include filename=".."/>` is replaced by the children of the included file's
`<scene>` (searched relative to the including file, then the `<path value=".."/>`
folders); `<alias id=".." as=".."/>` binds a second identifier. Every object with an
`id` is listed in `Document.ids`, and `Document.resolve` follows a `<ref id=".."/>`.

Files written for Mitsuba before 2.0 (`<scene version="0.6.0">`) are upgraded as
Mitsuba 3 upgrades them: property names in camelCase become snake_case (`toWorld` ->
`to_world`, `intIOR` -> `int_ior`, `sampleCount` -> `sample_count`), and the `diffuse`
BSDF's `diffuse_reflectance` becomes `reflectance`.

Errors are `MitsubaXMLError`s (a `SceneError`) whose message starts with the element,
its line and its file.
"""

import dataclasses
import os
import re
import xml.parsers.expat

from mcrender.assembly import SceneError

__all__ = ["Document", "Element", "MitsubaXMLError", "read_document"]

_PARAMETER = re.compile(r"\$([A-Za-z_][A-Za-z0-9_]*)")
"""A `$name` reference in an attribute value."""


class MitsubaXMLError(SceneError):
    """A Mitsuba scene file that mcrender cannot read; the message names element, line, file."""


@dataclasses.dataclass
class Element:
    """One XML element: its tag, attributes, children, and where it was written.

    **Fields:**

    - `tag`: e.g. `"shape"`, `"float"`, `"transform"`.
    - `attributes`: name -> value, after `$name` substitution.
    - `children`: the child elements in document order (includes spliced in).
    - `line`, `file`: where the element starts.
    - `version`: the `(major, minor, patch)` version of the file it comes from.
    """

    tag: str
    attributes: dict[str, str]
    children: list["Element"]
    line: int
    file: str
    version: tuple[int, int, int] = (3, 0, 0)

    @property
    def type(self) -> str | None:
        """The `type` attribute (the plugin of an object element), or `None`."""
        return self.attributes.get("type")

    @property
    def name(self) -> str | None:
        """The `name` attribute (the property an element sets), or `None`."""
        return self.attributes.get("name")

    def where(self) -> str:
        """`<tag type="..."> (line N of FILE)`, for messages."""
        label = self.tag
        for key in ("type", "name", "id"):
            if key in self.attributes:
                label += f' {key}="{self.attributes[key]}"'
        return f"<{label}> (line {self.line} of {self.file})"

    def error(self, message: str) -> MitsubaXMLError:
        """A `MitsubaXMLError` whose message starts with `where()`."""
        return MitsubaXMLError(f"{self.where()}: {message}")


@dataclasses.dataclass
class Document:
    """A parsed scene: its `<scene>` root, the objects by id, and the file search path.

    **Fields:**

    - `root`: the `<scene>` element, with includes spliced in and `<default>`,
      `<include>`, `<path>` and `<alias>` elements removed.
    - `ids`: id (or alias) -> the object element.
    - `search_path`: the folders named by `<path>` elements, absolute.
    - `path`: the scene file.
    """

    root: Element
    ids: dict[str, Element]
    search_path: list[str]
    path: str

    def resolve(self, ref: Element) -> Element:
        """The object a `<ref id=".."/>` refers to."""
        target = ref.attributes.get("id")
        if target is None:
            raise ref.error("a <ref> needs an `id` attribute naming the object it refers to.")
        if target not in self.ids:
            known = ", ".join(sorted(self.ids)) or "none"
            raise ref.error(f"no object has the id {target!r} (the ids in the scene: {known}).")
        return self.ids[target]

    def find_file(self, filename: str, element: Element) -> str:
        """The path of `filename` (relative to `element`'s file, then the search path)."""
        return _find_file(filename, element, self.search_path)


@dataclasses.dataclass
class _State:
    """What the expansion pass carries: parameter values, ids, search path, include stack."""

    user: dict[str, str]
    defaults: dict[str, str]
    ids: dict[str, Element]
    aliases: list[Element]
    search_path: list[str]
    including: list[str]


def read_document(path: str | os.PathLike, parameters=None) -> Document:
    """Parse a Mitsuba scene file (and its includes) into a `Document`.

    **Arguments:**

    - `path`: the `.xml` file; its root must be `<scene version="...">`.
    - `parameters`: `{name: value}` for `$name` references (Mitsuba's `-D name=value`);
      they take precedence over the file's `<default>`s. Values are converted with
      `str`.

    **Returns:** the `Document`. Raises `MitsubaXMLError` for malformed XML, a missing
    version, an unknown `$name`, a missing or recursive include, a duplicate id or an
    alias of an unknown id.
    """
    path = os.path.abspath(os.fspath(path))
    user = {str(k): str(v) for k, v in (parameters or {}).items()}
    state = _State(user, {}, {}, [], [], [path])
    root = _parse_file(path)
    _check_scene_root(root)
    children = _expand_children(root, state)
    root = dataclasses.replace(root, children=children)
    for alias in state.aliases:
        source, target = alias.attributes.get("id"), alias.attributes.get("as")
        if source is None or target is None:
            raise alias.error("an <alias> needs the attributes `id` and `as`.")
        if source not in state.ids:
            raise alias.error(f"no object has the id {source!r}, so it cannot be aliased.")
        _register(state, target, state.ids[source], alias)
    return Document(root=root, ids=state.ids, search_path=state.search_path, path=path)


def _parse_file(path: str) -> Element:
    """The raw element tree of one XML file, with line numbers (expat)."""
    parser = xml.parsers.expat.ParserCreate()
    stack: list[Element] = []
    roots: list[Element] = []

    def start(tag, attributes):
        element = Element(tag, dict(attributes), [], parser.CurrentLineNumber, path)
        (stack[-1].children if stack else roots).append(element)
        stack.append(element)

    def end(_tag):
        stack.pop()

    parser.StartElementHandler = start
    parser.EndElementHandler = end
    try:
        with open(path, "rb") as f:
            parser.ParseFile(f)
    except FileNotFoundError:
        raise MitsubaXMLError(
            f"Could not read the Mitsuba scene file {path!r}: no such file."
        ) from None
    except IsADirectoryError:
        raise MitsubaXMLError(
            f"Could not read the Mitsuba scene file {path!r}: it is a directory."
        ) from None
    except PermissionError:
        raise MitsubaXMLError(
            f"Could not read the Mitsuba scene file {path!r}: permission denied."
        ) from None
    except xml.parsers.expat.ExpatError as err:
        raise MitsubaXMLError(
            f"The Mitsuba scene file {path!r} is not well-formed XML: "
            f"{xml.parsers.expat.ErrorString(err.code)} on line {err.lineno}, column "
            f"{err.offset + 1}."
        ) from None
    return roots[0]


def _check_scene_root(root: Element) -> None:
    """The root must be `<scene>` with a `version` attribute; sets the file's version."""
    if root.tag != "scene":
        raise root.error(
            "the root element of a Mitsuba scene file must be <scene version=...>, "
            f"not <{root.tag}>."
        )
    text = root.attributes.get("version")
    if text is None:
        raise root.error(
            'the <scene> element has no `version` attribute (e.g. version="3.0.0"); Mitsuba '
            "needs it to know which spelling of the format the file uses."
        )
    try:
        parts = [int(p) for p in text.split(".")]
    except ValueError:
        raise root.error(f"the scene version {text!r} is not of the form 3.0.0.") from None
    version = tuple((parts + [0, 0, 0])[:3])
    _set_version(root, version)


def _set_version(element: Element, version: tuple[int, int, int]) -> None:
    """Record the file version on every element of one file's tree."""
    element.version = version
    for child in element.children:
        _set_version(child, version)


def _expand_children(parent: Element, state: _State) -> list[Element]:
    """`parent`'s children with parameters substituted and the directives carried out."""
    out = []
    for child in parent.children:
        child.attributes = _substituted(child, state)
        if child.version < (2, 0, 0):
            _upgrade_v1(child, parent)
        if child.tag == "default":
            _define_default(child, state)
        elif child.tag == "include":
            out.extend(_include(child, state))
        elif child.tag == "path":
            _add_search_path(child, state)
        elif child.tag == "alias":
            state.aliases.append(child)
        else:
            if "id" in child.attributes and child.tag != "ref":
                _register(state, child.attributes["id"], child, child)
            child.children = _expand_children(child, state)
            out.append(child)
    return out


def _substituted(element: Element, state: _State) -> dict[str, str]:
    """The element's attributes with every `$name` replaced by its parameter value."""

    def value(match):
        name = match.group(1)
        if name in state.user:
            return state.user[name]
        if name in state.defaults:
            return state.defaults[name]
        raise element.error(
            f"the parameter ${name} has no value: define it with "
            f'<default name="{name}" value="..."/> before its first use, or pass '
            f"parameters={{{name!r}: ...}}."
        )

    if element.tag == "default":  # its own value is not substituted
        return dict(element.attributes)
    return {k: _PARAMETER.sub(value, v) for k, v in element.attributes.items()}


def _define_default(element: Element, state: _State) -> None:
    """`<default name="n" value="v"/>`: `$n` is `v` unless the caller gave a value."""
    name, value = element.attributes.get("name"), element.attributes.get("value")
    if name is None or value is None:
        raise element.error("a <default> needs the attributes `name` and `value`.")
    state.defaults.setdefault(name, value)


def _include(element: Element, state: _State) -> list[Element]:
    """The expanded children of the included file's `<scene>`."""
    filename = element.attributes.get("filename")
    if filename is None:
        raise element.error("an <include> needs a `filename` attribute.")
    path = _find_file(filename, element, state.search_path)
    if path in state.including:
        chain = " -> ".join(os.path.basename(p) for p in [*state.including, path])
        raise element.error(f"the include is recursive ({chain}).")
    root = _parse_file(path)
    _check_scene_root(root)
    state.including.append(path)
    try:
        return _expand_children(root, state)
    finally:
        state.including.pop()


def _add_search_path(element: Element, state: _State) -> None:
    """`<path value="folder"/>`: also look for files there (relative to this file)."""
    value = element.attributes.get("value")
    if value is None:
        raise element.error("a <path> needs a `value` attribute naming a folder.")
    folder = os.path.join(os.path.dirname(element.file), value)
    if not os.path.isdir(folder):
        raise element.error(f"the folder {value!r} ({folder}) does not exist.")
    state.search_path.append(os.path.abspath(folder))


def _find_file(filename: str, element: Element, search_path: list[str]) -> str:
    """`filename` relative to `element`'s file, then each search folder; or an error."""
    if os.path.isabs(filename):
        candidates = [filename]
    else:
        folders = [os.path.dirname(element.file), *search_path]
        candidates = [os.path.join(folder, filename) for folder in folders]
    for candidate in candidates:
        if os.path.isfile(candidate):
            return os.path.abspath(candidate)
    raise element.error(
        f"the file {filename!r} was not found (looked in: "
        f"{', '.join(os.path.dirname(c) or '.' for c in candidates)})."
    )


def _register(state: _State, name: str, element: Element, where: Element) -> None:
    """Bind `name` to `element`; a second object with the same id is an error."""
    if name in state.ids and state.ids[name] is not element:
        first = state.ids[name]
        raise where.error(f"the id {name!r} is already used by {first.where()}.")
    state.ids[name] = element


def _camel_to_snake(name: str) -> str:
    """`toWorld` -> `to_world`, `intIOR` -> `int_ior` (an underscore before each capital
    that follows a lowercase letter or digit, then lowercase)."""
    return re.sub(r"(?<=[a-z0-9])([A-Z])", r"_\1", name).lower()


def _upgrade_v1(element: Element, parent: Element) -> None:
    """Rename a pre-2.0 property name the way Mitsuba 3 does (module docstring)."""
    name = element.attributes.get("name")
    if name is None or element.tag == "default":
        return
    name = _camel_to_snake(name)
    if parent.tag == "bsdf" and parent.type == "diffuse" and name == "diffuse_reflectance":
        name = "reflectance"
    element.attributes["name"] = name
