"""The fitting report a clinic files in the patient's record (``GET
/api/decoders/{id}/report``): participant, session, decoder, the parameters in use with their
history, the offline metrics and figures, the hand-matching tasks with their statistics and
the audit chain's head — as a PDF (:func:`render_pdf`) or the same as HTML
(:func:`render_html`). Finished tasks are kept for it by :mod:`.tasks`."""

from .data import Report, collect
from .html import render_html
from .pdf import render_pdf
from .tasks import record_task, stored_task, tasks_of, with_statistics

__all__ = ["Report", "collect", "record_task", "render_html", "render_pdf", "stored_task",
           "tasks_of", "with_statistics"]
