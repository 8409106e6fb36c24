"""benchmarks/run_all.py: a rerun of some benchmarks (`--only`) replaces their sections and every target row of theirs."""

from __future__ import annotations

from benchmarks.run_all import kept_with


def page(commit: str, machine: str, targets: list[str], sections: dict[str, str]) -> list[str]:
    lines = ["# Benchmarks", "", f"- machine: {machine}", f"- commit {commit}, today", "", "## Targets", "",
             "| target | benchmark | met | measured |", "| --- | --- | --- | --- |", *targets]
    for name, body in sections.items():
        lines += ["", f"## {name}", "", body]
    return lines


def test_a_rerun_drops_the_old_rows_of_its_benchmark_even_under_names_it_no_longer_writes():
    old = page("aaa", "box", ["| step <= 10 ms, old name | training | met | 9 ms |",
                              "| step <= 10 ms, other old name | training | **not met** | 12 ms |",
                              "| RSS bounded | long_mission | met | flat |"],
               {"training": "old table", "long_mission": "memory table"})
    new = page("bbb", "box", ["| step <= 10 ms, new name | training | **not met** | 11 ms |"], {"training": "new table"})
    text = "\n".join(kept_with("\n".join(old) + "\n", new, ["training"]))
    assert "old name" not in text and "old table" not in text
    assert "| step <= 10 ms, new name | training | **not met** | 11 ms |" in text and "new table" in text
    assert "| RSS bounded | long_mission | met | flat |" in text and "memory table" in text  # not rerun: kept
    rows = [line for line in text.split("\n") if line.startswith("| step") or line.startswith("| RSS")]
    assert rows[0].startswith("| step <= 10 ms, new name")  # in the place of the first old row of its benchmark
    assert "- rerun with --only training: commit bbb, today" in text and "another machine" not in text


def test_rows_of_a_benchmark_new_to_the_file_are_added_and_another_machine_is_named():
    old = page("aaa", "box", ["| RSS bounded | long_mission | met | flat |"], {"long_mission": "memory table"})
    new = page("bbb", "bigger box", ["| cache >= 3x | study | met | 3.1x |"], {"study": "study table"})
    text = "\n".join(kept_with("\n".join(old) + "\n", new, ["study"]))
    table = [line for line in text.split("\n") if line.startswith("| ") and "---" not in line][1:]
    assert table == ["| RSS bounded | long_mission | met | flat |", "| cache >= 3x | study | met | 3.1x |"]
    assert "on another machine (machine: bigger box)" in text and "study table" in text
