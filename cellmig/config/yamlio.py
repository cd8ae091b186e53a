"""YAML loaded safely, remembering the line of every value.

`load(text, filename)` returns (data, lines) where lines maps a dotted path ("model.
material.mu", "domain.cells.1") to its 1-based line. Only plain YAML is accepted: a tag
such as !!python/object is an error with its line, and so is a duplicate key.
"""
from __future__ import annotations

import yaml


class YAMLError(ValueError):
    def __init__(self, filename: str, line: int | None, message: str):
        self.filename, self.line, self.message = filename, line, message
        super().__init__(f"{filename}:{line}: {message}" if line else f"{filename}: {message}")


_PLAIN_TAGS = {"tag:yaml.org,2002:" + t for t in ("str", "int", "float", "bool", "null", "map", "seq")}


def load(text: str, filename: str = "<config>"):
    loader = None
    try:
        loader = yaml.SafeLoader(text)
        node = loader.get_single_node()
    except yaml.MarkedYAMLError as exc:
        line = exc.problem_mark.line + 1 if exc.problem_mark else None
        raise YAMLError(filename, line, f"malformed YAML: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise YAMLError(filename, None, f"malformed YAML: {exc}".replace("\n", " ")) from None
    finally:
        if loader is not None:
            loader.dispose()
    lines: dict[str, int] = {}
    if node is None:
        return {}, lines
    try:
        data = _walk(loader, node, "", lines, filename)
    except yaml.YAMLError as exc:   # a scalar the constructor rejects (e.g. a bad timestamp)
        raise YAMLError(filename, None, f"malformed YAML: {exc}") from None
    if not isinstance(data, dict):
        raise YAMLError(filename, node.start_mark.line + 1, "a config is a mapping of sections (domain:, model:, ...)")
    return data, lines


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
