"""Router, launch, configurations and recorder of a multi-process deployment.

router.py: the project's Zenoh router (`handarm router`). Launch, recorder and the
configurations for one and several hosts come with the supervisor issue.
"""
