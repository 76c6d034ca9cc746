"""The page's panels, one folder of widgets each: map, scans, search, candidates, export.

Each panel builds its own handles and callbacks, calls `localizer` and `app.state`, and
draws through `app.scene`. A panel reaches the rest of the page only through the `Host`
interface (`app.panels.host`), which `app.session.Session` (one per browser tab) implements.
"""
