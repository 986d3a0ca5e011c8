"""The workflows: trackcmp's jobs as functions a Python user calls, each returning what it made.

* :func:`compare` (:mod:`.compare`): a source (or a simulated scenario) -> its cached sequence ->
  every tracker evaluated on the same windows -> results.json and a report;
* :func:`self_train` (:mod:`.selftrain`): ``compare --train``, a learned tracker trained on part of
  the user's own data and compared on the rest;
* :func:`sequence_from_source` (:mod:`.sources`): a sequence as is, or a recording converted into the cache;
* :func:`print_summary` (:mod:`.summary`): the results' tables on the terminal.

The command line (:mod:`trackcmp.commands`) parses options, calls one of these and prints.
"""

from .compare import Comparison, compare, tracker_listing
from .selftrain import SelfTraining, check_train_options, self_train, training_config
from .sources import sequence_from_source
from .summary import print_summary

__all__ = ["Comparison", "compare", "tracker_listing", "SelfTraining", "check_train_options", "self_train", "training_config",
           "sequence_from_source", "print_summary"]
