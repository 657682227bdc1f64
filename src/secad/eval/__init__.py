"""Evaluation by the paper's protocol (supplement, section 1) and HTML reports.

- `secad.eval.metrics.evaluate(pred, gt, program=None, *, seed=0)`: CD, ECD, NC, #P, IoU, validity.
- `secad.eval.report.write_report(folder)`: report.html for a model folder.
"""
