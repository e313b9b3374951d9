"""Every tracker of the package that py-pde knows by name can be used by that name.

py-pde builds a named tracker with no arguments (``tracker="progress"``); the
package's trackers all need their data (masks, a film, a PDE), so none of them may
be registered under a name that would fail when used.
"""

import inspect

from pde.trackers.base import TrackerBase

import trackers


def test_no_tracker_of_the_package_is_registered_by_name():
    ours = {name: cls for name, cls in TrackerBase._subclasses.items()
            if cls.__module__.split(".")[0] == "trackers"}
    assert ours == {}


def test_the_exported_trackers_are_py_pde_trackers():
    exported = [getattr(trackers, n) for n in trackers.__all__]
    classes = [c for c in exported if inspect.isclass(c) and issubclass(c, TrackerBase)]
    assert len(classes) >= 8
