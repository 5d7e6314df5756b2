"""Where the signals come from and where they are kept (docs/design.md, "Signals"): the feature
sources the live loop reads (:mod:`.sources`: a session replay, the simulated participant, LSL;
:mod:`.raw_sources`: raw EMG / neural streams framed into features, with their
:mod:`.source_checks`), the signal monitor (:mod:`.monitor`) and the cued recording of a
training session (:mod:`.recording`, :mod:`.recording_job`), which run in an acquisition
process of their own (:mod:`.acquisition_process`) that the live service calls
(:mod:`.signal_calls`). This package never imports :mod:`handtune.live`; the loop imports it."""
