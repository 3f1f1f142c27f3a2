"""The DBC is ready for a microcontroller: cantools' generated C compiles cleanly and packs and
unpacks every message exactly like cantools' Python encoder."""

from __future__ import annotations

import random
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from cantools.database.can import Message
from cantools.database.can.c_source import camel_to_snake_case

from wsan_nav.dbc import DBC_PATH, load_database

DB_NAME = "wsan"
SEED = 20240501
RANDOM_SETS = 20
CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2"]

HARNESS_HEAD = f"""\
#include <stdio.h>
#include <string.h>

#include "{DB_NAME}.h"

static int read_value(long long *value)
{{
    return scanf("%lld", value) == 1;
}}

static int read_bytes(uint8_t *dst, size_t size)
{{
    char hex[17];
    unsigned int byte;
    size_t i;

    if (scanf("%16s", hex) != 1 || strlen(hex) != 2 * size) {{
        return 0;
    }}
    for (i = 0; i < size; i++) {{
        if (sscanf(&hex[2 * i], "%2x", &byte) != 1) {{
            return 0;
        }}
        dst[i] = (uint8_t)byte;
    }}
    return 1;
}}

static void print_bytes(const uint8_t *src, int size)
{{
    int i;

    for (i = 0; i < size; i++) {{
        printf("%02x", src[i]);
    }}
}}
"""

# Reads the message's raw signal values and its Python-encoded bytes, prints the C-packed bytes
# of the values and the C-unpacked values of the bytes.
CHECK_TEMPLATE = """
static int check_{name}(void)
{{
    struct {prefix}_t in;
    struct {prefix}_t out;
    uint8_t packed[{macro}_LENGTH];
    uint8_t encoded[{macro}_LENGTH];
    long long value;
    int size;

    memset(&in, 0, sizeof(in));
{reads}
    if (!read_bytes(encoded, sizeof(encoded))) {{
        return 0;
    }}
    size = {prefix}_pack(packed, &in, sizeof(packed));
    if (size != (int){macro}_LENGTH || {prefix}_unpack(&out, encoded, sizeof(encoded)) != 0) {{
        return 0;
    }}
    print_bytes(packed, size);
{prints}
    printf("\\n");
    return 1;
}}
"""

MAIN_TEMPLATE = """
int main(void)
{{
    int message;
    int ok;

    while (scanf("%d", &message) == 1) {{
        switch (message) {{
{cases}
        default:
            ok = 0;
            break;
        }}
        if (!ok) {{
            fprintf(stderr, "bad input for message %d\\n", message);
            return 1;
        }}
    }}
    return 0;
}}
"""


def harness_source(messages: list[Message]) -> str:
    """C source with one check function per message, selected by its index on stdin."""
    checks = []
    cases = []
    for index, message in enumerate(messages):
        name = camel_to_snake_case(message.name)
        fields = [camel_to_snake_case(signal.name) for signal in message.signals]
        reads = "\n".join(
            f"    if (!read_value(&value)) {{\n        return 0;\n    }}\n    in.{field} = value;"
            for field in fields
        )
        prints = "\n".join(f'    printf(" %lld", (long long)out.{field});' for field in fields)
        checks.append(
            CHECK_TEMPLATE.format(
                name=name,
                prefix=f"{DB_NAME}_{name}",
                macro=f"{DB_NAME}_{name}".upper(),
                reads=reads,
                prints=prints,
            )
        )
        cases.append(f"        case {index}:\n            ok = check_{name}();\n            break;")
    return HARNESS_HEAD + "".join(checks) + MAIN_TEMPLATE.format(cases="\n".join(cases))


def value_sets(message: Message, rng: random.Random) -> list[dict[str, int]]:
    """All minima, all maxima, then random in-range values, in the message's signal order."""
    bounds = {signal.name: (int(signal.minimum), int(signal.maximum)) for signal in message.signals}
    minima = {name: low for name, (low, _) in bounds.items()}
    maxima = {name: high for name, (_, high) in bounds.items()}
    randoms = [
        {name: rng.randint(low, high) for name, (low, high) in bounds.items()}
        for _ in range(RANDOM_SETS)
    ]
    return [minima, maxima, *randoms]


def run(command: list[str], stdin: str = "") -> str:
    """Run a command; fail the test with its output if it does not succeed."""
    result = subprocess.run(command, input=stdin, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, f"{command[0]} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout


def test_generated_c_packs_and_unpacks_every_message_like_python(tmp_path: Path) -> None:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not on PATH: cannot compile cantools' generated C source")
    db = load_database()
    messages = list(db.messages)
    for message in messages:
        assert not message.is_multiplexed(), f"{message.name}: the harness has no multiplexing"
        for signal in message.signals:
            assert (signal.scale, signal.offset, signal.is_float) == (1, 0, False), (
                f"{message.name}.{signal.name}: the harness assumes raw == physical integers"
            )

    run(
        [sys.executable, "-m", "cantools", "generate_c_source", "--database-name", DB_NAME]
        + ["-o", str(tmp_path), str(DBC_PATH)]
    )
    header = (tmp_path / f"{DB_NAME}.h").read_text()
    generated = set(re.findall(rf"^int {DB_NAME}_(\w+)_pack\(", header, flags=re.MULTILINE))
    assert generated == {camel_to_snake_case(message.name) for message in messages}

    harness = tmp_path / "harness.c"
    harness.write_text(harness_source(messages))
    binary = tmp_path / "harness"
    run(
        [gcc, *CFLAGS, "-I", str(tmp_path), str(tmp_path / f"{DB_NAME}.c"), str(harness)]
        + ["-o", str(binary)]
    )

    rng = random.Random(SEED)
    cases = [
        (index, message, values, db.encode_message(message.name, values, scaling=False))
        for index, message in enumerate(messages)
        for values in value_sets(message, rng)
    ]
    stdin = "".join(
        f"{index} {' '.join(map(str, values.values()))} {encoded.hex()}\n"
        for index, _, values, encoded in cases
    )
    lines = run([str(binary)], stdin).splitlines()

    checked: set[str] = set()
    for (_, message, values, encoded), line in zip(cases, lines, strict=True):
        packed_hex, *unpacked = line.split()
        assert bytes.fromhex(packed_hex) == encoded, f"C pack of {message.name} {values}"
        assert dict(zip(values, map(int, unpacked), strict=True)) == values, (
            f"C unpack of {message.name} {encoded.hex()}"
        )
        checked.add(message.name)
    assert len(checked) == len(db.messages)
