"""The ranking report of a sweep: report.json, the CSVs and index.html.

`write_report` (writer.py) writes all three from the policies' statistics and
ground truth. data.py computes each table's numbers, recommendation.py the
policy the report recommends, json_file.py / csv_files.py / html_page.py
the files, schema.py report.json's contract, catalogue.py and figures.py
the paper's figures, demo.py a synthetic sweep to preview the page.
"""

from common import lazy as _lazy

__getattr__, __dir__, __all__ = _lazy.exports(__name__, {
    'write_report': 'evaluation.report.writer'})
