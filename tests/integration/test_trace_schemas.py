"""A trace read by an outside tool: every channel's declared JSON schema (generated from the
message Structs, protocol/schemas.py) validates every message on it, with the jsonschema library
alone, and the schemas name every field (unknown ones are refused, not passed over)."""

import json

import jsonschema
import pytest
from mcap.reader import make_reader

from runtime_helpers import UpRun

pytestmark = pytest.mark.slow

# what a lockstep patrol5 run under `up` with a lossy channel and the local layer carries
EXPECTED = {"RobotState", "Nominal", "Command", "Plan", "CoordStatus", "NodeStatus", "RunEnd",
            "Beacon", "Bundle", "Exchange", "Inventory", "ChannelTick", "TraceMeta"}


def objects(schema):
    """Every object subschema with named properties, anywhere in `schema`."""
    if isinstance(schema, dict):
        if "properties" in schema:
            yield schema
        for v in schema.values():
            yield from objects(v)
    elif isinstance(schema, list):
        for v in schema:
            yield from objects(v)


def check_trace(path) -> dict[str, int]:
    """Messages per schema of the MCAP trace at `path`, each validated against its channel's
    declared schema (AssertionError at the first that fails, or at a schema that leaves a field
    undescribed)."""
    seen: dict[str, int] = {}
    with open(path, "rb") as f:
        validators = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.message_encoding != "json":
                continue  # the Foxglove scene channels (protobuf)
            if schema.id not in validators:
                declared = json.loads(schema.data)
                jsonschema.Draft202012Validator.check_schema(declared)
                assert declared.get("properties"), f"{channel.topic}: no fields described ({schema.name})"
                for obj in objects(declared):
                    assert obj.get("additionalProperties") is False, f"{schema.name}: {obj.get('title')} open"
                validators[schema.id] = jsonschema.Draft202012Validator(declared)
            errors = list(validators[schema.id].iter_errors(json.loads(message.data)))
            assert not errors, f"{channel.topic} ({schema.name}): {errors[0].message[:300]}"
            name = schema.name.partition(".")[2].partition("/")[0]
            seen[name] = seen.get(name, 0) + 1
    return seen


def test_every_channel_schema_validates_every_message_on_it_and_names_every_field(tmp_path):
    with UpRun("patrol5.toml", tmp_path, "--duration", "4", "--faults", "loss10", "--set", "local.enabled=true",
               "--no-report") as up:
        code, _, stderr = up.wait(timeout=240)
    assert code == 0, stderr
    seen = check_trace(tmp_path / "trace.mcap")
    assert EXPECTED <= set(seen), sorted(EXPECTED - set(seen))
