"""YAML loaded safely, remembering the line of every value.

`load(text, filename)` returns (data, lines) where lines maps a dotted path ("model.
material.mu", "domain.cells.1") to its 1-based line. Only plain YAML is accepted: a tag
such as !!python/object is an error with its line, and so is a duplicate key.

A config is bounded before it is built: at most MAX_BYTES of text, MAX_DEPTH levels of
nesting (PyYAML's composer recurses, so a deeper document would end in a RecursionError),
and MAX_VALUES values once its aliases are expanded (ten levels of ×10 anchors, "billion
laughs", are 10¹⁰ values in a few hundred bytes). The depth is counted on the parser's
events and the expanded size on the composed node graph, where an alias is a shared
node, so neither check builds what it bounds.
"""
from __future__ import annotations

import os
import stat

import yaml

MAX_BYTES = 1_000_000
MAX_DEPTH = 64
MAX_VALUES = 100_000


class YAMLError(ValueError):
    def __init__(self, filename: str, line: int | None, message: str):
        self.filename, self.line, self.message = filename, line, message
        super().__init__(f"{filename}:{line}: {message}" if line else f"{filename}: {message}")


_PLAIN_TAGS = {"tag:yaml.org,2002:" + t for t in ("str", "int", "float", "bool", "null", "map", "seq")}


def read_text(path: str, limit: int = MAX_BYTES, what: str = "config file") -> str:
    """The text of a regular file of at most `limit` bytes; OSError (with a reason a user
    can act on) for a FIFO, a device, a folder or a larger file, before anything is read
    (reading /dev/zero or a FIFO without a writer would never end)."""
    check_regular_file(path, limit, what)
    with open(path, encoding="utf-8") as fh:
        text = fh.read(limit + 1)
    if len(text.encode("utf-8")) > limit:
        raise OSError(f"is larger than {limit / 1e6:g} MB, more than a {what} can sensibly be")
    return text


def check_regular_file(path: str, limit: int, what: str) -> None:
    """OSError unless `path` is a regular file of at most `limit` bytes (followed links allowed)."""
    st = os.stat(path)
    if stat.S_ISDIR(st.st_mode):
        raise IsADirectoryError(f"is a folder, not a {what}")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a device" if
                stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "not a regular file")
        raise OSError(f"is {kind}, not a regular file: a {what} must be a regular file")
    if st.st_size > limit:
        raise OSError(f"is {st.st_size / 1e6:.3g} MB, larger than the {limit / 1e6:g} MB a {what} may be")


def load(text: str, filename: str = "<config>"):
    if len(text) > MAX_BYTES:
        raise YAMLError(filename, None, f"the config is {len(text)} characters, more than the {MAX_BYTES} "
                        "a config may have")
    _check_depth(text, filename)
    loader = None
    try:
        loader = yaml.SafeLoader(text)
        node = loader.get_single_node()
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark else None
        raise YAMLError(filename, line, f"malformed YAML: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise YAMLError(filename, None, f"malformed YAML: {exc}".replace("\n", " ")) from None
    except RecursionError:      # the depth check above should have caught it: never a traceback
        raise YAMLError(filename, None, f"the config is nested too deeply (more than {MAX_DEPTH} levels)") from None
    finally:
        if loader is not None:
            loader.dispose()
    lines: dict[str, int] = {}
    if node is None:
        return {}, lines
    _check_size(node, filename)
    try:
        data = _walk(loader, node, "", lines, filename)
    except yaml.YAMLError as exc:   # a scalar the constructor rejects (e.g. a bad timestamp)
        raise YAMLError(filename, None, f"malformed YAML: {exc}") from None
    if not isinstance(data, dict):
        raise YAMLError(filename, node.start_mark.line + 1, "a config is a mapping of sections (domain:, model:, ...)")
    return data, lines


def _check_depth(text: str, filename: str) -> None:
    """Refuse more than MAX_DEPTH nested sequences/mappings, counted on the parser's events
    (the parser is a state machine: no recursion), before the composer recurses into them."""
    depth = 0
    try:
        for ev in yaml.parse(text, Loader=yaml.SafeLoader):
            if isinstance(ev, yaml.CollectionStartEvent):
                depth += 1
                if depth > MAX_DEPTH:
                    line = ev.start_mark.line + 1 if ev.start_mark else None
                    raise YAMLError(filename, line, f"the config is nested more than {MAX_DEPTH} levels deep")
            elif isinstance(ev, yaml.CollectionEndEvent):
                depth -= 1
    except yaml.YAMLError:
        return      # malformed: the composer below says where, with the same words as before


def _check_size(root, filename: str) -> None:
    """Refuse a document that expands to more than MAX_VALUES values, aliases counted once
    per use, and an alias inside the node it names (a cycle, which would never end). The
    size of each node is computed once (memoised), so the check costs the distinct nodes."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            on_path.discard(key)
            kids = _children(node)
            total = 1 + sum(size[id(k)] for k in kids)
            size[key] = total
            if total > MAX_VALUES:
                raise YAMLError(filename, node.start_mark.line + 1,
                                f"the config expands to more than {MAX_VALUES} values (YAML aliases): "
                                "a config is a few hundred values")
            continue
        if key in size:
            continue
        if key in on_path:
            raise YAMLError(filename, node.start_mark.line + 1, "a YAML alias refers to a node that contains it")
        on_path.add(key)
        stack.append((node, True))
        for k in _children(node):
            if id(k) in on_path:
                raise YAMLError(filename, k.start_mark.line + 1, "a YAML alias refers to a node that contains it")
            if id(k) not in size:
                stack.append((k, False))


def _children(node) -> list:
    if isinstance(node, yaml.MappingNode):
        return [v for _, v in node.value]
    if isinstance(node, yaml.SequenceNode):
        return list(node.value)
    return []
def _walk(loader, node, path, lines, filename):
    line = node.start_mark.line + 1
    lines[path] = line
    if node.tag not in _PLAIN_TAGS:
        raise YAMLError(filename, line, f"{path or 'document'}: the YAML tag {node.tag!r} is not allowed "
                        "(configs are plain data)")
    if isinstance(node, yaml.MappingNode):
        out = {}
        for knode, vnode in node.value:
            if not isinstance(knode, yaml.ScalarNode):
                raise YAMLError(filename, knode.start_mark.line + 1, f"{path}: keys must be plain names")
            key = str(loader.construct_scalar(knode))
            sub = f"{path}.{key}" if path else key
            if key in out:
                raise YAMLError(filename, knode.start_mark.line + 1, f"{sub}: duplicate key")
            out[key] = _walk(loader, vnode, sub, lines, filename)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_walk(loader, v, f"{path}.{i}" if path else str(i), lines, filename) for i, v in enumerate(node.value)]
    return loader.construct_object(node, deep=True)


def dump(data) -> str:
    return yaml.safe_dump(data, sort_keys=False, default_flow_style=None, allow_unicode=True)

