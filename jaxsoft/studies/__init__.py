"""Batch placement studies: sweeps of tasks, settings and seeds, run on this machine or on
a Ray cluster, resumable, stored in SQLite, with a report (thesis Sec. 4.3 and beyond).

Pipeline: a study file (:mod:`.spec`) expands into runs; :func:`run_study` (:mod:`.api`)
skips those already in the database (:mod:`.store`) and hands the rest to an executor
(:mod:`.executors`: :mod:`.local` or :mod:`.ray_executor`), which executes each
(:mod:`.run`) into a :class:`RunRecord` (:mod:`.record`); :mod:`.report` turns the rows
into statistics per setting, a CSV and plots.
"""

from jaxsoft.studies.api import StudyOutcome, default_db, run_study
from jaxsoft.studies.executors import EXECUTORS
from jaxsoft.studies.progress import StudyProgress
from jaxsoft.studies.record import RunRecord
from jaxsoft.studies.report import SettingStats, StudyReport, study_report, write_csv
from jaxsoft.studies.report_plots import write_report_plots
from jaxsoft.studies.spec import Overrides, RunSpec, Study, load_study, study_runs
from jaxsoft.studies.store import StudyStore

__all__ = ["EXECUTORS", "Overrides", "RunRecord", "RunSpec", "SettingStats", "Study", "StudyOutcome", "StudyProgress",
           "StudyReport", "StudyStore", "default_db", "load_study", "run_study", "study_report", "study_runs",
           "write_csv", "write_report_plots"]
