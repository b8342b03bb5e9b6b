"""Router, launch, recorder and reports of a multi-process deployment.

router.py (`handarm router`), launch.py (`handarm launch`: processes.py starts them, operator.py
watches and commands the running system, scenarios.py says what runs), recorder.py
(`handarm record`) and recording.py (reading it back), report.py (`handarm report`) with
latency.py (end-to-end and per-hop latency from the messages' timestamps).
"""
