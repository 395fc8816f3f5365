"""Compute under a CPU share: the throttle and what it gives, and where a plugin's work runs.

One job per module: ``cpu_budget`` what a share means to CFS (pure arithmetic),
``throttle`` limiting a worker to a share (a CFS quota, else a duty cycle),
``cpu_meter`` the CPU a throttled worker got, ``thread`` the one thread that runs a
plugin's work, ``process`` compute in a child process under its own quota,
``thread_names`` OS-level thread names. Import from the modules; this package imports
none of them, so :mod:`lasp.shared.settings` can take ``cpu_budget`` alone.
"""
