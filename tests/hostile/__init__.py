"""Hostile inputs and misuses (issue 15): every one gets one line, exit status 2, no traceback, no debris."""
