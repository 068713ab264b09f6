"""The claims table of docs/fidelity.md (issue 29): its structure, its verdicts following from
the numbers of docs/claims.json, and the table being what the command writes."""

import json
import re
from pathlib import Path

import pytest

from pneuarm.study.claims import (
    BEGIN,
    END,
    HARDWARE,
    IDEAL,
    NOT_MEASURED,
    THESIS,
    Claim,
    holds,
    markdown,
    summary,
    verdict,
    verdict_text,
    write_docs,
)
from pneuarm.study.claims_rows import CLAIMS

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _results():
    return json.loads((DOCS / "claims.json").read_text())["claims"]


def _table_rows():
    doc = (DOCS / "fidelity.md").read_text()
    table = doc.split(BEGIN, 1)[1].split(END, 1)[0]
    return [line for line in table.splitlines() if re.match(r"\| \d+ \|", line)]


def test_every_claim_has_a_section_a_thesis_value_and_a_rule():
    assert len(CLAIMS) >= 30
    assert len({c.key for c in CLAIMS}) == len(CLAIMS)
    for c in CLAIMS:
        assert c.section.startswith("§") and c.thesis and c.rule and c.statement, c.key
        assert c.plant in ("testbed", "arm", "generic"), c.key
    sections = {c.section.split(",")[0].split(".")[0] for c in CLAIMS}
    assert {"§2", "§4", "§5", "§6"} <= sections  # §2.2.4 and Chapters 4-6


def test_the_docs_table_is_the_commands_output_from_claims_json():
    """docs/fidelity.md holds exactly what ``python -m pneuarm.study.claims --from-results``
    writes from docs/claims.json: one row per claim, in order."""
    results = _results()
    expected = markdown(CLAIMS, results) + "\n\n" + summary(CLAIMS, results)
    doc = (DOCS / "fidelity.md").read_text()
    assert doc.split(BEGIN, 1)[1].split(END, 1)[0].strip() == expected.strip()
    rows = _table_rows()
    assert len(rows) == len(CLAIMS)
    for k, (row, c) in enumerate(zip(rows, CLAIMS), 1):
        assert row.startswith(f"| {k} | {c.section} | ")


def test_every_verdict_follows_from_the_numbers():
    """Recomputed from the stored numbers and each claim's rule: reproduced where the rule holds
    in the ideal plant or the thesis-faithful configuration, explained where it holds only in
    an intervention, open otherwise; the docs' verdict column says the same."""
    results = _results()
    for row, c in zip(_table_rows(), CLAIMS):
        if c.key not in results:  # a claim the stored run has not reached: said so in its row
            assert verdict(c, {}) == (NOT_MEASURED, "") and f"**{NOT_MEASURED}**" in row, c.key
            continue
        numbers = results[c.key]
        assert set(numbers) == set(c.columns()), c.key  # every column measured
        kind, col = verdict(c, numbers)
        holding = [k for k in c.columns() if numbers[k] and holds(c, numbers[k])]
        if IDEAL in holding or THESIS in holding:
            assert kind == "reproduced"
        elif holding:
            assert (kind, col) == ("explained", holding[0])
        else:
            assert kind == "open"
        assert row.rstrip(" |").endswith(verdict_text(c, numbers)), c.key
        assert f"**{kind}**" in row


def test_no_claim_is_open_without_the_columns_tried_and_their_numbers():
    results = _results()
    for row, c in zip(_table_rows(), CLAIMS):
        if verdict(c, results.get(c.key, {}))[0] != "open":
            continue
        tried = row.split("**open** (tried: ", 1)[1]
        for col in c.columns():
            assert f"{col}: {c.show(results[c.key][col])}" in tried, (c.key, col)
        assert len(c.columns()) >= 2, f"{c.key}: open with a single column tried"


def _toy(rule=lambda n: n["x"] < 1.0) -> Claim:
    return Claim("toy", "§0", "toy", "x < 1", "x < 1", "testbed", lambda cells, col: {}, rule,
                 lambda n: f"{n['x']:.1f}", ("datasheet valve area", "other"))


def test_the_verdict_moves_with_the_numbers():
    """The same claim, three sets of numbers: the ideal plant holding, only an intervention
    holding, nothing holding (and a missing number never holds)."""
    toy = _toy()
    base = {IDEAL: {"x": 2.0}, HARDWARE: {"x": 3.0}, "datasheet valve area": {"x": 1.5}, "other": {"x": 0.5}}
    assert verdict(toy, base) == ("explained", "other")
    assert verdict(toy, {**base, IDEAL: {"x": 0.5}}) == ("reproduced", IDEAL)
    assert verdict(toy, {**base, HARDWARE: {"x": 0.2}}) == ("explained", HARDWARE)
    nothing = {**base, "other": {"x": None}}
    assert verdict(toy, nothing) == ("open", "")
    assert verdict(toy, {}) == (NOT_MEASURED, "")  # no column measured: not "open"
    assert "--only toy" in verdict_text(toy, {})
    text = verdict_text(toy, {**base, "other": {"x": 4.0}})
    assert text.startswith("**open**") and "datasheet valve area: 1.5" in text and "ideal: 2.0" in text
    arm = Claim("toy", "§6", "toy", "x < 1", "x < 1", "arm", lambda cells, col: {}, toy.holds, toy.show)
    assert verdict(arm, {IDEAL: {"x": 2.0}, HARDWARE: {"x": 2.0}, THESIS: {"x": 0.1}}) == ("reproduced", THESIS)


def test_write_docs_replaces_only_the_table(tmp_path):
    page = tmp_path / "page.md"
    page.write_text(f"head\n{BEGIN}\nold\n{END}\ntail\n")
    write_docs("new", page)
    assert page.read_text() == f"head\n{BEGIN}\nnew\n{END}\ntail\n"
    (tmp_path / "bare.md").write_text("no markers")
    with pytest.raises(ValueError, match="markers"):
        write_docs("new", tmp_path / "bare.md")


@pytest.mark.slow
def test_the_command_regenerates_a_claim(tmp_path):
    """The command end to end on two cheap claims: measured, stored, tabulated, verdicts from
    the numbers (the whole table: ``python -m pneuarm.study.claims``, about an hour)."""
    from pneuarm.study.claims import main

    page = tmp_path / "page.md"
    page.write_text(f"{BEGIN}\n{END}\n")
    out = tmp_path / "claims.json"
    assert main(["--results", str(out), "--docs", str(page), "--only", "horizons", "generic_cascade"]) == 0
    numbers = json.loads(out.read_text())["claims"]
    assert numbers["horizons"]["App. B.2's script model"]["k_u_5000"] == 4.0
    assert "**reproduced** in the ideal plant" in page.read_text()  # the generic plant's cascade
    assert main(["--results", str(out), "--docs", str(page), "--only", "nope"]) == 2
