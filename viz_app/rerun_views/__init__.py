"""The views of an episode recording in Rerun, one module per view; viz_app.rerun_stream logs
them (log_trace) and sends recordings to files and viewers.

    paths           entity paths, the application id, the `step` timeline
    map_view        map/units/{allies,enemies}, map/attacks, map/border, map/attention/agent_<i>
    role_view       roles/agents, roles/trail, roles/caption
    attention_view  attention/agent_<i>/{entities,status,heads}, attention/mixer(_tokens)
    series_view     q/agent_<i>, episode/values/*, episode/per_step/*
    info_view       episode/info, roles/profiles
    role_names      role names per cluster from mcrr_core.roles
    blueprint       the layout
    columns         column helpers (step index, tensors per row, markdown)

Colours come from viz_app.palette and the role projection from viz_app.projection, both shared
with the dashboard.
"""
