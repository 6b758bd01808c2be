//! What the two backends share word for word: decoding result rows into the store's row types,
//! and the boxing glue from each backend's inherent async methods to the object-safe [`Store`]
//! trait. Both are macros over the backend's row or store type, because the column decoding is
//! the same text for `SqliteRow` and `PgRow` but not one generic function without heavy bounds.
//!
//! [`Store`]: super::Store

/// Defines `field_from_row`, `measurement_from_row`, `fit_from_row` and `plan_from_row` for a
/// backend's row type. Column names are the ones both migrations create.
macro_rules! row_decoders {
    ($row:ty) => {
        fn field_from_row(r: &$row) -> Result<StoredField, StoreError> {
            Ok(StoredField {
                id: r.try_get("id")?,
                name: r.try_get("name")?,
                config_json: r.try_get("config")?,
                hyperparameters_json: r.try_get("hyperparameters")?,
                plot_count: r.try_get("plot_count")?,
                version: r.try_get("version")?,
                created_at: r.try_get("created_at")?,
                measurement_count: r.try_get("measurement_count")?,
                fit_count: r.try_get("fit_count")?,
                plan_count: r.try_get("plan_count")?,
            })
        }

        fn measurement_from_row(r: &$row) -> Result<StoredMeasurement, StoreError> {
            Ok(StoredMeasurement {
                seq: r.try_get("seq")?,
                version: r.try_get("version")?,
                measurement_id: r.try_get("measurement_id")?,
                plot_id: r.try_get("plot_id")?,
                kind: r.try_get("kind")?,
                value: r.try_get("value")?,
                std: r.try_get("std")?,
                robot_id: r.try_get("robot_id")?,
                measured_at: r.try_get("measured_at")?,
                received_at: r.try_get("received_at")?,
            })
        }

        fn fit_from_row(r: &$row) -> Result<StoredFit, StoreError> {
            Ok(StoredFit {
                id: r.try_get("id")?,
                version: r.try_get("version")?,
                hyperparameters_json: r.try_get("hyperparameters")?,
                log_marginal_likelihood: r.try_get("log_marginal_likelihood")?,
                created_at: r.try_get("created_at")?,
            })
        }

        fn plan_from_row(r: &$row) -> Result<StoredPlan, StoreError> {
            Ok(StoredPlan {
                id: r.try_get("id")?,
                field_id: r.try_get("field_id")?,
                version: r.try_get("version")?,
                request_json: r.try_get("request")?,
                response_json: r.try_get("response")?,
                created_at: r.try_get("created_at")?,
            })
        }
    };
}

/// Implements [`Store`](super::Store) for a backend by boxing its inherent async methods
/// (`create`, `list`, `get`, `delete`, `version`, `append`, `page`, `fit`, `latest_fit`, `plan`,
/// `latest_plan`, `round_trip`, `probe_write`); writes go through the backend's `full` mark.
macro_rules! forward_store {
    ($store:ty, $backend:literal) => {
        impl Store for $store {
            fn backend(&self) -> &'static str {
                $backend
            }
            fn create_field(&self, new: NewField) -> StoreFuture<'_, StoredField> {
                Box::pin(async move { self.full.track(self.create(new).await) })
            }
            fn list_fields(&self) -> StoreFuture<'_, Vec<FieldSummaryRow>> {
                Box::pin(self.list())
            }
            fn get_field<'a>(&'a self, id: &'a str) -> StoreFuture<'a, Option<StoredField>> {
                Box::pin(self.get(id))
            }
            fn delete_field<'a>(&'a self, id: &'a str) -> StoreFuture<'a, bool> {
                Box::pin(async move { self.full.track(self.delete(id).await) })
            }
            fn field_version<'a>(&'a self, id: &'a str) -> StoreFuture<'a, Option<i64>> {
                Box::pin(self.version(id))
            }
            fn append_measurements<'a>(
                &'a self,
                field_id: &'a str,
                batch: Vec<NewMeasurement>,
            ) -> StoreFuture<'a, AppendOutcome> {
                Box::pin(async move { self.full.track(self.append(field_id, batch).await) })
            }
            fn measurements<'a>(
                &'a self,
                field_id: &'a str,
                after_seq: i64,
                limit: i64,
            ) -> StoreFuture<'a, Vec<StoredMeasurement>> {
                Box::pin(self.page(field_id, after_seq, limit))
            }
            fn save_fit<'a>(
                &'a self,
                field_id: &'a str,
                hyperparameters_json: String,
                log_marginal_likelihood: f64,
            ) -> StoreFuture<'a, i64> {
                Box::pin(async move {
                    self.full.track(
                        self.fit(field_id, hyperparameters_json, log_marginal_likelihood)
                            .await,
                    )
                })
            }
            fn last_fit<'a>(&'a self, field_id: &'a str) -> StoreFuture<'a, Option<StoredFit>> {
                Box::pin(self.latest_fit(field_id))
            }
            fn save_plan<'a>(
                &'a self,
                field_id: &'a str,
                version: i64,
                request_json: String,
                response_json: String,
            ) -> StoreFuture<'a, i64> {
                Box::pin(async move {
                    self.full.track(
                        self.plan(field_id, version, request_json, response_json)
                            .await,
                    )
                })
            }
            fn last_plan<'a>(&'a self, field_id: &'a str) -> StoreFuture<'a, Option<StoredPlan>> {
                Box::pin(self.latest_plan(field_id))
            }
            fn ping(&self) -> StoreFuture<'_, ()> {
                Box::pin(async move {
                    self.round_trip().await?;
                    if self.full.is_set() {
                        self.full.track(self.probe_write().await)?;
                    }
                    Ok(())
                })
            }
        }
    };
}

pub(super) use {forward_store, row_decoders};
