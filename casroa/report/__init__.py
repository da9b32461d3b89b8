"""What a run writes: ``summary.json`` (:mod:`.summary`), ``table.md`` (:mod:`.table`, with the
comparison of controllers, the paper's table and every slice's section), the benchmark table, and
the results folder that holds them (:mod:`.results_folder`)."""

from casroa.report.results_folder import ResultsFolder as ResultsFolder
from casroa.report.summary import problem_summary as problem_summary
from casroa.report.summary import to_json as to_json
from casroa.report.table import markdown_table as markdown_table

__all__ = ["ResultsFolder", "markdown_table", "problem_summary", "to_json"]
