"""docs/protocol.md is the firmware team's contract: its message tables, schema text and
timeout figures must be those of hw_bridge (so a device written from the document alone
speaks to this host)."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from hw_bridge import messages as m
from hw_bridge.link import LinkTiming

DOC = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
WIRE_TYPE = {"B": "u8", "I": "u32", "Q": "u64", "i": "i32"}
FIELD = re.compile(r"\b(u8|u32|u64|i32) (\w+)")
SIZE = re.compile(r"\((\d+)(?: \+ (\d+)n)? B[;)]")


def _rows() -> dict[str, list[str]]:
    """Message name -> the cells of its row in the §5.1 and §5.2 tables."""
    rows = {}
    for line in DOC.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        hex_type = len(cells) >= 3 and re.fullmatch(r"0x[0-9A-F]{2}", cells[0])
        if hex_type and cells[1] in m.MsgType.__members__:
            rows[cells[1]] = cells
    return rows


ROWS = _rows()


def _cases() -> list[tuple[str, str, m.Layout, int]]:
    cases = []
    for code, layout in m.REQUESTS.items():
        cases.append((m.MsgType(code).name, "request", layout, 2))
    for code, layout in m.REPLIES.items():
        cases.append((m.MsgType(code).name, "reply", layout, 3))
    for code, layout in m.UNSOLICITED.items():
        cases.append((m.MsgType(code).name, "device", layout, 2))
    return cases


@pytest.mark.parametrize(("name", "side", "layout", "column"), _cases())
def test_every_message_layout_in_the_doc_matches_the_table(
    name: str, side: str, layout: m.Layout, column: int
) -> None:
    row = ROWS.get(name)
    assert row is not None, f"{name} has no row in docs/protocol.md §5"
    assert int(row[0], 16) == m.MsgType[name]
    cell = row[column]
    if not layout.fmt:
        assert cell.startswith("empty"), f"{name} {side}: {cell!r}"
        return
    fields = FIELD.findall(cell)
    fixed = [(WIRE_TYPE[c], f) for c, f in zip(layout.fmt, layout.cls._fields, strict=False)]
    assert fields[: len(fixed)] == fixed, f"{name} {side} fields differ: {cell!r}"
    assert [t for t, _ in fields[len(fixed) :]] == ["i32"] * layout.cols, f"{name} {side} vector"
    size = SIZE.search(cell)
    assert size is not None, f"{name} {side}: no byte size in {cell!r}"
    assert int(size.group(1)) == layout.fixed.size, f"{name} {side}: fixed size"
    assert int(size.group(2) or 0) == 4 * layout.cols, f"{name} {side}: bytes per joint"


def test_event_ack_has_no_reply_in_the_doc() -> None:
    assert m.MsgType.EVENT_ACK not in m.REPLIES and "no reply" in ROWS["EVENT_ACK"][3]


def test_schema_text_and_hash_are_in_the_doc() -> None:
    block = DOC.split(f"**0x{m.SCHEMA_HASH:08x}**", 1)[1].split("```")[1]
    assert "".join(block.split()) == m._schema_text()


@pytest.mark.parametrize(("latency", "figure"), [(0.001, "9.8 ms"), (0.016, "39.8 ms")])
def test_timeout_figures_in_the_doc(latency: float, figure: str) -> None:
    timeout = LinkTiming(1_000_000, latency).reply_timeout(12)
    assert f"{timeout * 1e3:.1f} ms" == figure and figure in DOC
