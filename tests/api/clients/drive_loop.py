"""Drives phenoplan's whole loop through the client openapi-python-client generated from
api/openapi.json (tests/api/contract.rs generates it and runs this against a real server).

usage: python drive_loop.py BASE_URL TOKEN

Every step goes through the generated functions and models; a wrong status, a response the
client cannot parse, or a value out of its documented range fails the run (exit status 1).
"""

import math
import sys

from phenoplan_client import AuthenticatedClient, Client
from phenoplan_client.api.fields import create_field, delete_field, get_field, list_fields
from phenoplan_client.api.measurements import list_measurements, post_measurements
from phenoplan_client.api.model import fit, map_svg, plan, predict
from phenoplan_client.models import (
    CreateField,
    FieldDetail,
    FieldList,
    FitBody,
    FitResponse,
    HeadingBody,
    IngestResult,
    KindBody,
    MapLayer,
    MeasurementBatch,
    MeasurementBody,
    MeasurementPage,
    NoiseBody,
    PlanBody,
    PlanResponse,
    PlotBody,
    PlotPosition,
    PoseBody,
    PredictBody,
    PredictResponse,
    Problem,
    RowsRangesBody,
    RowsRangesLayout,
)
from phenoplan_client.models.predict_body_truth_type_0 import PredictBodyTruthType0
from phenoplan_client.types import UNSET, Unset

COLUMNS, RANGES = 4, 6


def truth(c: int, r: int) -> float:
    return 10.0 + 2.0 * math.sin(c * 0.9) + 0.5 * r


def expect(value, kind, what):
    if not isinstance(value, kind):
        raise SystemExit(f"{what}: expected {kind.__name__}, got {value!r}")
    return value


def main() -> None:
    base, token = sys.argv[1], sys.argv[2]
    client = AuthenticatedClient(base_url=base, token=token, timeout=60.0)

    # Without the token the server answers 401, which the client parses as a Problem.
    anonymous = Client(base_url=base, timeout=60.0)
    denied = expect(list_fields.sync(client=anonymous), Problem, "list without a token")
    assert denied.status == 401, denied

    plots = [
        PlotBody(
            id=f"c{c}r{r}",
            position=PlotPosition(column=c, range_=r),
            features=[float(c), float(r)],
            holdout=(c == 0 and r == RANGES),
        )
        for c in range(COLUMNS)
        for r in range(1, RANGES + 1)
    ]
    body = CreateField(
        name="client loop",
        layout=RowsRangesLayout(
            rows_ranges=RowsRangesBody(plot_columns=COLUMNS, ranges=RANGES, alley_every=3)
        ),
        features=["column", "range"],
        plots=plots,
        noise=NoiseBody(static_std=0.5, mobile_std=2.5),
    )
    created = create_field.sync_detailed(client=client, body=body)
    assert created.status_code == 201, created
    field = expect(created.parsed, FieldDetail, "create")
    assert created.headers["etag"] == '"0"', created.headers
    assert field.gp is None and not field.fitted and field.version == 0, field
    assert field.created_at.year >= 2020, field.created_at
    field_id = field.id

    # A field without hyperparameters cannot plan yet: 409 as a Problem.
    pose = PoseBody(cell=[0, 0], heading=HeadingBody.S)
    refused = expect(
        plan.sync(field_id, client=client, body=PlanBody(pose=pose)), Problem, "unfitted plan"
    )
    assert refused.status == 409 and refused.type_ == "urn:phenoplan:problem:not-fitted", refused

    readings = [
        MeasurementBody(
            plot_id=f"c{c}r{r}",
            kind=KindBody.STATIC if (c + r) % 2 == 0 else KindBody.MOBILE,
            value=truth(c, r),
            measurement_id=f"m-{c}-{r}",
            robot_id="robot-1",
            measured_at="2026-06-01T10:15:00Z",
        )
        for c in range(COLUMNS)
        for r in range(1, RANGES)
    ]
    batch = MeasurementBatch(measurements=readings)
    ingested = expect(
        post_measurements.sync(field_id, client=client, body=batch), IngestResult, "ingest"
    )
    assert ingested.accepted == len(readings) and ingested.duplicates == 0, ingested
    again = expect(
        post_measurements.sync(field_id, client=client, body=batch), IngestResult, "re-ingest"
    )
    assert again.accepted == 0 and again.duplicates == len(readings), again

    # A bad reading is a 422 Problem naming the member.
    bad = MeasurementBatch(
        measurements=[MeasurementBody(plot_id="nowhere", kind=KindBody.STATIC, value=1.0)]
    )
    problem = expect(post_measurements.sync(field_id, client=client, body=bad), Problem, "bad")
    assert problem.status == 422 and problem.pointer == "/measurements/0/plot_id", problem

    # Fit with the body left out (the client sends none), then with options.
    fitted = expect(fit.sync(field_id, client=client), FitResponse, "fit without a body")
    assert math.isfinite(fitted.log_marginal_likelihood), fitted
    refit = fit.sync_detailed(field_id, client=client, body=FitBody(restarts=2, seed=3))
    refit_body = expect(refit.parsed, FitResponse, "fit with options")
    assert refit.headers["etag"] == f'"{refit_body.version}"', refit.headers

    detail = get_field.sync_detailed(field_id, client=client)
    current = expect(detail.parsed, FieldDetail, "get")
    assert current.fitted and current.gp is not None, current
    etag = detail.headers["etag"]
    assert etag == f'"{current.version}"', (etag, current.version)

    planned = plan.sync_detailed(
        field_id, client=client, body=PlanBody(pose=pose, p=3, slack=2), if_match=etag
    )
    the_plan = expect(planned.parsed, PlanResponse, "plan")
    assert len(the_plan.static_plots) == 3, the_plan
    assert all(len(cell) == 2 for cell in the_plan.path), the_plan.path
    assert the_plan.path[0] == [0, 0] and the_plan.version == current.version, the_plan
    assert planned.headers["etag"] == etag, planned.headers
    stale = expect(
        plan.sync(field_id, client=client, body=PlanBody(pose=pose), if_match='"0"'),
        Problem,
        "stale If-Match",
    )
    assert stale.status == 412, stale

    everything = expect(predict.sync(field_id, client=client), PredictResponse, "predict all")
    assert len(everything.predictions) == COLUMNS * RANGES, everything
    assert isinstance(everything.mae, Unset), everything.mae
    assert all(p.variance >= 0 and math.isfinite(p.mean) for p in everything.predictions)
    truth_map = PredictBodyTruthType0.from_dict({"c0r6": truth(0, RANGES)})
    held = predict.sync_detailed(
        field_id, client=client, body=PredictBody(holdout=True, truth=truth_map)
    )
    holdout = expect(held.parsed, PredictResponse, "predict holdout")
    assert [p.plot_id for p in holdout.predictions] == ["c0r6"], holdout
    assert isinstance(holdout.mae, float) and holdout.mae >= 0, holdout.mae
    assert held.headers["etag"] == etag, held.headers

    svg = map_svg.sync_detailed(field_id, client=client, layer=MapLayer.STD)
    assert svg.status_code == 200 and svg.content.startswith(b"<svg"), svg.content[:80]

    listed = expect(list_fields.sync(client=client), FieldList, "list")
    assert [f.id for f in listed.fields] == [field_id], listed

    seen, cursor = [], None
    for _ in range(100):
        page = expect(
            list_measurements.sync(
                field_id, client=client, limit=7, cursor=cursor if cursor else UNSET
            ),
            MeasurementPage,
            "page",
        )
        seen.extend(m.measurement_id for m in page.measurements)
        if page.next_ is None:
            break
        cursor = page.next_
    assert sorted(seen) == sorted(r.measurement_id for r in readings), seen

    gone = delete_field.sync_detailed(field_id, client=client)
    assert gone.status_code == 204, gone
    missing = expect(get_field.sync(field_id, client=client), Problem, "get after delete")
    assert missing.status == 404, missing
    print("loop done: create, ingest, fit, plan, predict, map, list, page, delete")


if __name__ == "__main__":
    main()
