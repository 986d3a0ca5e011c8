"""Learned occupancy trackers: the DeepTracking family (ConvGRU models, Spatial Transformer), trained
self-supervised with ``trackcmp train`` and run as online trackers (:func:`deeptracking.filter.load_tracker`).

Import the submodules you need (``deeptracking.models``, ``.train``, ``.filter``, ...); importing the
package itself stays light.  See ``deeptracking/README.md``.
"""
