"""Browser panels, the views: each module builds one part of a client's GUI and refreshes it from the studio.

``app/panels/X.py`` is the view of the logic in ``app/<concern>/X.py`` (see :mod:`app`);
:mod:`app.panels.client_view` puts one browser's panels and scene mirror together.
"""
