"""Table 1 of the curiosity experiment as text."""

from __future__ import annotations

from typing import Any

from curio.experiments._methods import method_model


def format_table(table: dict[str, Any]) -> str:
    """Table 1 as text: Avg SSE on D_0 u D_1 and on the held-out set, mean +- std over seeds.

    Machines whose region models were consolidated also get a row with their
    numbers before the consolidation, and the active/offline ratio is the last line.
    """
    lines = [f"{'machine':<34}{'Avg SSE (D0 u D1)':>22}{'Avg SSE (held-out)':>22}"]
    paper = {"offline": "0.4251", "active": "0.2120"}

    def line(label: str, row: dict[str, Any], note: str = "") -> str:
        return (f"{label:<34}{row['avg_sse']:>14.5f} +- {row['std']:<7.5f}{row['heldout_avg_sse']:>13.5f} +- "
                f"{row['heldout_std']:<7.5f}{note}")

    for name, row in table.items():
        if name in ("config", "per_seed"):
            continue
        lines.append(line(name, row, f"  (paper: {paper[name]})" if name in paper else ""))
        if "before_consolidation" in row:
            lines.append(line(f"  {name}, not consolidated", row["before_consolidation"]))
    if "offline" in table:
        for name in (m for m in table if m not in ("config", "per_seed", "offline") and method_model(m) == "iac"):
            ratio = table[name]["avg_sse"] / table["offline"]["avg_sse"]
            lines.append(f"{name} / offline on D0 u D1: {ratio:.3f} ({'paper' if name == 'active' else 'the paper, IAC'}: 0.499)")
    return "\n".join(lines)
