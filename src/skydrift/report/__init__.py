"""The analysis report of one flight log: a PNG figure and an interactive, self-contained HTML page.

Both draw the same ``timeline.Timeline`` (what was scored, SD against T, the decision
state, the warnings, position, attitude, flight modes, what was not scored and why) on
one time axis: ``png.plot_report`` with matplotlib, ``html.write_html`` with bokeh.
"""

from .html import write_html
from .png import plot_report
from .timeline import Timeline, build_timeline

__all__ = ["Timeline", "build_timeline", "plot_report", "write_html"]
