"""tools.dash: ``fleet dash``, the live terminal dashboard. model.py (what was heard, pure),
render.py (model -> rich renderables, pure), app.py (Zenoh subscriptions and the rich Live
loop)."""
