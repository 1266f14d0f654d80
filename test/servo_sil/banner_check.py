"""Test helper: the network line of a run's output agrees with its node table's sockets column."""

from __future__ import annotations

import re


def assert_banner_agrees(output: str) -> str:
    """Check the ``network:`` line against the table's counts; returns the line."""
    lines = output.splitlines()
    banners = [line for line in lines if line.startswith("network: ")]
    assert len(banners) == 1, banners
    banner = banners[0]
    header = next(i for i, line in enumerate(lines) if line.startswith("| node "))
    cells = []
    for row in lines[header + 2 :]:
        if not row.startswith("|"):
            break
        cell = row.split("|")[3].strip()
        if cell != "-":
            cells.append(cell)
    assert cells, "no sockets column in the node table"
    total = sum(int(cell.split(",")[0]) for cell in cells)
    beyond = sum(int(m) for c in cells for m in re.findall(r"(\d+) beyond loopback", c))
    send = sum(int(m) for c in cells for m in re.findall(r"(\d+) send-only", c))
    processes = len(cells)
    where = f"{processes} process{'es' if processes != 1 else ''}"
    if not beyond:
        assert banner.startswith(f"network: all {total} sockets in {where} on loopback"), banner
        assert all(cell.endswith("all on loopback") for cell in cells), cells
        return banner
    assert banner.startswith(f"network: {total} sockets in {where}; "), (banner, cells)
    if send:
        assert f"; {send} send-only UDP sockets beyond loopback" in banner, (banner, cells)
    else:
        assert "send-only" not in banner, (banner, cells)
    if beyond - send:
        assert f"{beyond - send} sockets beyond loopback that receive" in banner, (banner, cells)
    else:
        assert banner.endswith("nothing listens beyond loopback"), (banner, cells)
    return banner
