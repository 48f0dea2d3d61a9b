"""What ``physflow eval`` shows while it runs: one bar for the whole evaluation and a line per event.

The bar counts finished trials (read-back ones included) and shows how many are running and
how many failed (no success; those that crashed, ``error``, counted apart too). Lines go to stderr above the bar: one per trial
that ends (``[12/40] PlaceCup_panda seed 3: success, 41.2 s``) and one per notice (a trial rerun
because its config changed, a worker that died). Without a bar (``show_progress=False``) the
lines still print: they are the evaluation's log.
"""

from __future__ import annotations

import sys


def trial_line(entry: dict, describe: str) -> str:
    """How one finished trial reads: success / failure class / error, and its total seconds."""
    if entry["success"]:
        verdict = "success"
    elif entry["failure_class"] == "error":
        verdict = f"error: {entry.get('error', '')}".splitlines()[0]
    else:
        verdict = f"failed ({entry['failure_class']})"
    total = entry["seconds"].get("total")
    return f"{describe}: {verdict}" + (f", {total:.1f} s" if isinstance(total, (int, float)) else "")


class EvalProgress:
    """The bar and the lines of one evaluation of ``total`` trials."""

    def __init__(self, total: int, *, show_bar: bool, stream=None) -> None:
        from tqdm import tqdm

        self.stream = stream if stream is not None else sys.stderr
        self.total, self.done, self.running, self.failed, self.crashed = total, 0, 0, 0, 0
        self.notes: list[str] = []  # every notice, for the report
        self.bar = tqdm(total=total, desc="trials", disable=not show_bar, dynamic_ncols=True, file=self.stream)

    def note(self, text: str) -> None:
        """A notice (a rerun, a dead worker): one line above the bar, kept in ``notes``."""
        self.notes.append(text)
        self._say(text)

    def _say(self, text: str) -> None:
        if self.bar.disable:
            print(text, file=self.stream, flush=True)
        else:
            self.bar.write(text, file=self.stream)

    def _refresh(self) -> None:
        crashed = f" ({self.crashed} crashed)" if self.crashed else ""
        self.bar.set_postfix_str(f"running {self.running}, failed {self.failed}{crashed}")

    def read_back(self, entries: list) -> None:
        """Trials finished by earlier runs: counted at once, one line for all of them."""
        if not entries:
            return
        self.done += len(entries)
        self.failed += sum(not e["success"] for e in entries)
        self.crashed += sum(e["failure_class"] == "error" for e in entries)
        self.bar.update(len(entries))
        self._say(f"{len(entries)} of {self.total} trials read back from earlier runs")
        self._refresh()

    def started(self) -> None:
        self.running += 1
        self._refresh()

    def finished(self, entry: dict, describe: str) -> None:
        """A trial ended (``entry``: its summary.json outcome)."""
        self.running = max(0, self.running - 1)
        self.done += 1
        self.failed += not entry["success"]
        self.crashed += entry["failure_class"] == "error"
        self._say(f"[{self.done}/{self.total}] " + trial_line(entry, describe))
        self.bar.update(1)
        self._refresh()

    def close(self) -> None:
        self.bar.close()
