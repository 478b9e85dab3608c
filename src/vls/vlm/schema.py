"""The JSON answers a model must give, and their parsers: each fault is a `ResponseError` that
says where and what (it is sent back to the model in a repair round).

The schemas are files (`prompts/*.schema.json`, shown to the model as they are); `validate`
enforces the subset of JSON Schema they use: type, enum, required, properties with
additionalProperties false, items, min/maxItems, min/maxLength, minimum/maximum.
"""

from __future__ import annotations

import json
import re
from functools import cache
from importlib import resources
from typing import Any

from vls.control.stages import Decision

MAX_ANSWER_CHARS = 100_000
_TYPES = {"object": dict, "array": list, "string": str, "integer": int, "number": int | float,
          "boolean": bool}


class ResponseError(ValueError):
    """A model's answer that is not the JSON asked for."""


@cache
def load_schema(name: str) -> dict:
    """`name` is "program_response" or "decision_response"."""
    text = resources.files("vls.vlm").joinpath(f"prompts/{name}.schema.json").read_text()
    return json.loads(text)


def extract_json(text: str) -> Any:
    """The JSON value in an answer: the whole text, a ```json fenced block, or the outermost
    {...}."""
    if not isinstance(text, str):
        raise ResponseError(f"the answer must be text, got {type(text).__name__}")
    if len(text) > MAX_ANSWER_CHARS:
        raise ResponseError(f"the answer is too long ({len(text)} > {MAX_ANSWER_CHARS} chars)")
    if "{" not in text:
        raise ResponseError("no JSON object found in the answer; answer with one JSON object only")
    fenced = re.search(r"```(?:json)?\s*\n(.*?)```", text, re.S)
    candidates = [text.strip()] + ([fenced.group(1).strip()] if fenced else [])
    start, end = text.find("{"), text.rfind("}")
    if 0 <= start < end:
        candidates.append(text[start:end + 1])
    error = ""
    for c in candidates:
        try:
            return json.loads(c)
        except json.JSONDecodeError as e:
            error = f"not valid JSON: {e.msg} (line {e.lineno}, column {e.colno})"
        except RecursionError:
            error = "the JSON is nested too deeply"
    raise ResponseError(error + "; answer with one JSON object only")


def validate(value: Any, schema: dict, where: str = "answer") -> None:
    if "enum" in schema and value not in schema["enum"]:
        raise ResponseError(f"{where}: {value!r} is not one of {schema['enum']}")
    kind = schema.get("type")
    if kind is not None:
        ok = isinstance(value, _TYPES[kind]) and not (isinstance(value, bool)
                                                      and kind in ("integer", "number"))
        if not ok:
            raise ResponseError(f"{where}: must be {'an' if kind[0] in 'aio' else 'a'} {kind}, "
                                f"got {type(value).__name__} {str(value)[:40]!r}")
    if isinstance(value, int | float) and not isinstance(value, bool):
        if value != value or value in (float("inf"), float("-inf")):
            raise ResponseError(f"{where}: must be a finite number")
        if "minimum" in schema and value < schema["minimum"]:
            raise ResponseError(f"{where}: {value} is below the minimum {schema['minimum']}")
        if "maximum" in schema and value > schema["maximum"]:
            raise ResponseError(f"{where}: {value} is above the maximum {schema['maximum']}")
    if isinstance(value, str):
        if len(value) < schema.get("minLength", 0):
            raise ResponseError(f"{where}: must not be empty")
        if len(value) > schema.get("maxLength", MAX_ANSWER_CHARS):
            raise ResponseError(f"{where}: longer than {schema['maxLength']} characters")
    if isinstance(value, list):
        if not schema.get("minItems", 0) <= len(value) <= schema.get("maxItems", 10**6):
            raise ResponseError(f"{where}: needs {schema.get('minItems', 0)} to "
                                f"{schema.get('maxItems')} items, got {len(value)}")
        for i, item in enumerate(value):
            validate(item, schema.get("items", {}), f"{where}[{i}]")
    if isinstance(value, dict) and kind == "object":
        props = schema.get("properties", {})
        if schema.get("additionalProperties") is False:
            unknown = sorted(set(value) - set(props))
            if unknown:
                raise ResponseError(f"{where}: unknown key(s) {unknown}; allowed: "
                                    f"{sorted(props)}")
        missing = [k for k in schema.get("required", []) if k not in value]
        if missing:
            raise ResponseError(f"{where}: missing key(s) {missing}")
        for k, v in value.items():
            if k in props:
                validate(v, props[k], f"{where}.{k}")


def parse_program_response(text: str) -> list[dict]:
    """The stages of a synthesis answer (validated), as program-format stage mappings."""
    data = extract_json(text)
    validate(data, load_schema("program_response"))
    for i, s in enumerate(data["stages"]):
        if s["reinforce"] > s["advance"]:
            raise ResponseError(f"answer.stages[{i}]: reinforce ({s['reinforce']}) must not "
                                f"exceed advance ({s['advance']})")
    return [dict(s) for s in data["stages"]]


def parse_decision_response(text: str, n_stages: int) -> Decision:
    """A stage decision; 'goto' must name a stage 0..n_stages-1."""
    data = extract_json(text)
    validate(data, load_schema("decision_response"))
    action, stage = data["action"], data.get("stage")
    if action == "goto":
        if stage is None:
            raise ResponseError("answer: 'goto' needs 'stage' (the stage index to go to)")
        if not 0 <= stage < n_stages:
            raise ResponseError(f"answer.stage: {stage} is out of range; the program has stages "
                                f"0..{n_stages - 1}")
    elif stage is not None:
        raise ResponseError(f"answer: 'stage' is only for 'goto', not {action!r}")
    return Decision(action, stage if action == "goto" else None, str(data.get("reason", "")))
