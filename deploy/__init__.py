"""Router, launch, configurations and recorder of a multi-process deployment.

Not built yet: it comes with the supervisor issue.
"""
