"""The browser side of magjax: ``magjax view`` (a 3D viewer for BEAT2-format motions, with their audio) and
``magjax serve`` (the same page plus generation from uploads and live gestures from the microphone).
``server`` is the aiohttp application, ``motions`` what the page draws, ``studio`` the generation behind
it; the page itself (HTML, JavaScript, the vendored three.js) is in ``static/``."""

THREE_VERSION = "0.187.0"  # static/vendor/three: the npm package three at this version
