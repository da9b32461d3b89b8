"""Writing run results: summary.json, table.md (atomic writes)."""

from casroa.atomic import write_atomic as write_atomic
from casroa.atomic import write_text_atomic as write_text_atomic
from casroa.report.summary import markdown_table as markdown_table
from casroa.report.summary import problem_summary as problem_summary
from casroa.report.summary import to_json as to_json

__all__ = ["markdown_table", "problem_summary", "to_json", "write_atomic", "write_text_atomic"]
