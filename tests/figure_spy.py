"""The figure a drawing function saves, caught at ``Figure.savefig`` so a test can read its axes."""

from __future__ import annotations


def saved_figure(monkeypatch) -> dict:
    """``{"fig": Figure}`` once the code under test saves a figure (``monkeypatch``: pytest's)."""
    import matplotlib.figure

    saved: dict = {}
    orig = matplotlib.figure.Figure.savefig

    def spy(self, *a, **k):
        saved["fig"] = self
        return orig(self, *a, **k)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    return saved
